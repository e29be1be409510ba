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


# The report's own checks of a result (camlidar.report.model.automatic_warnings), by name. A
# warning that says what one of them says carries its name (:class:`Coded`), and the report
# then shows the warning instead of repeating it with its own words.
LENS_FOLDS = "lens_folds"
FEW_CORRESPONDENCES = "few_correspondences"
OUTLIERS = "outliers"
POORLY_DETERMINED = "poorly_determined"
NO_UNCERTAINTY = "no_uncertainty"
NOT_CONVERGED = "not_converged"
CHECK_CODES = (LENS_FOLDS, FEW_CORRESPONDENCES, OUTLIERS, POORLY_DETERMINED, NO_UNCERTAINTY, NOT_CONVERGED)


class Coded(str):
    """A warning that says what one of the report's own checks says, named by ``code`` (one of
    :data:`CHECK_CODES`; "" for none). It is its text wherever warnings go. The report told
    them by phrases found in any warning before, and so took the joint solve's rejected lens
    ("the joint solve's lens was not taken (... the lens folds inside the image ...)") for
    the check of the final lens, and a coverage warning ("... the distortion and the focal
    length are poorly determined outside that region") for the check of the sigmas, and
    left those checks out."""

    code: str

    def __new__(cls, text: str, code: str = "") -> Coded:
        if code and code not in CHECK_CODES:
            raise ValueError(f"unknown check code {code!r} (one of {CHECK_CODES})")
        self = super().__new__(cls, text)
        self.code = code
        return self


class Concern(Coded):
    """A warning that puts the run's result in doubt on its own: the verdict is then at best
    "uncertain", and calibrate does not search the translation on the image edges (whose
    translation would absorb the doubted rotation or lens). It is its text wherever warnings
    go (the log, the report, YAML); :func:`camlidar.trust.assess.concerns_from` tells it from
    the other warnings by its type. Phrases matched in the text did that before, and matched
    where a later warning quoted one: an SfM run again on other frames after the first had
    failed ("SfM on 12 frames failed (its motion agrees with the LiDAR's over fewer than 3
    consecutive frames): it was run again on 20 frames") made its good retry's result doubted."""


# yaml.safe_dump represents a str by its exact type only; a multi-representer covers the subclasses.
yaml.SafeDumper.add_multi_representer(Coded, yaml.representer.SafeRepresenter.represent_str)
