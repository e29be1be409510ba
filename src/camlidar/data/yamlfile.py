"""Reading the YAML files users write (calibrations, lidar.yaml, training configs, camera_info):
one clear line naming the file for a missing, malformed or non-text file."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

from camlidar.errors import InputError


def read_yaml(path: str | os.PathLike, missing: str = "file not found") -> Any:
    """The parsed document of ``path``; InputError(path, ...) when it cannot be read as YAML."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, missing)
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(path, f"malformed YAML{where}") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a text file") from None


def read_yaml_mapping(path: str | os.PathLike, what: str, missing: str = "file not found") -> dict:
    """:func:`read_yaml` of a file that must hold a mapping (an empty file is an empty one);
    ``what`` says which in the error, e.g. "a training config"."""
    data = read_yaml(path, missing)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InputError(path, f"not {what} (expected a YAML mapping)")
    return data
