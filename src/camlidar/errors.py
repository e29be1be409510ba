"""User-facing errors, and the warnings that put a result in doubt.

Anything a user can cause (a bad file, a wrong flag, data that cannot be calibrated)
raises :class:`CamlidarError`; the CLI prints its message as one line and exits with
a non-zero code, without a traceback. Programming errors stay ordinary exceptions.
A run that finishes but doubts its own result says so with a :class:`Concern`.
"""

from __future__ import annotations

import yaml


class CamlidarError(Exception):
    """An error caused by the user's input, reported as one clear line."""


class InputError(CamlidarError):
    """A file or folder given by the user is missing, malformed or incomplete."""

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class Concern(str):
    """A warning that puts the run's result in doubt on its own: the verdict is then at best
    "uncertain", and calibrate does not search the translation on the image edges (whose
    translation would absorb the doubted rotation or lens). It is its text wherever warnings
    go (the log, the report, YAML); :func:`camlidar.trust.assess.concerns_from` tells it from
    the other warnings by its type. Phrases matched in the text did that before, and matched
    where a later warning quoted one: an SfM run again on other frames after the first had
    failed ("SfM on 12 frames failed (its motion agrees with the LiDAR's over fewer than 3
    consecutive frames): it was run again on 20 frames") made its good retry's result doubted."""

    __slots__ = ()


# yaml.safe_dump represents a str by its exact type only.
yaml.SafeDumper.add_representer(Concern, yaml.representer.SafeRepresenter.represent_str)
