"""User-facing errors.

Anything a user can cause (a bad file, a wrong flag, data that cannot be calibrated)
raises :class:`CamlidarError`; the CLI prints its message as one line and exits with
a non-zero code, without a traceback. Programming errors stay ordinary exceptions.
"""

from __future__ import annotations


class CamlidarError(Exception):
    """An error caused by the user's input, reported as one clear line."""


class InputError(CamlidarError):
    """A file or folder given by the user is missing, malformed or incomplete."""

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
