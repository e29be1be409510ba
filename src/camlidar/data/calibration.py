"""The :class:`Calibration` of one camera and one LiDAR, and its ``calibration.yaml`` file.

Schema (extra keys allowed; either section may be absent in a partial initial guess)::

    camera:
      model: pinhole-radtan
      width: 1242
      height: 375
      fx: 721.5
      fy: 721.5
      cx: 609.6
      cy: 172.9
      distortion: [k1, k2, p1, p2, k3]
    lidar_to_camera:          # X_cam = R * X_lidar + t, metres
      rotation: [[r11, r12, r13], [r21, r22, r23], [r31, r32, r33]]
      translation: [tx, ty, tz]
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from camlidar.data.yamlfile import read_yaml
from camlidar.errors import InputError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose

CAMERA_MODEL = "pinhole-radtan"


def _new_file_mode() -> int:
    """The mode an ordinary new file gets: 0666 minus the umask (mkstemp's files are 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write via a temporary file in the same folder + rename: never a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        # Outputs are meant to be shared: not the private 0600 of the temporary file.
        os.chmod(tmp, _new_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 text atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _number(path: Path, section: dict, key: str, where: str) -> float:
    if key not in section:
        raise InputError(path, f"missing field '{where}.{key}'")
    value = section[key]
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InputError(path, f"field '{where}.{key}' must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise InputError(path, f"field '{where}.{key}' must be finite, got {value!r}")
    return out


def _matrix(path: Path, value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(path, f"field '{where}' must be numbers of shape {shape}") from None
    if arr.shape != shape:
        raise InputError(path, f"field '{where}' must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(path, f"field '{where}' must be finite")
    return arr


def camera_from_dict(section: Any, path: Path, where: str = "camera") -> Camera:
    if not isinstance(section, dict):
        raise InputError(path, f"section '{where}' must be a mapping")
    model = section.get("model", CAMERA_MODEL)
    if model not in (CAMERA_MODEL, "plumb_bob", "radtan", "pinhole"):
        raise InputError(path, f"field '{where}.model' is '{model}'; only '{CAMERA_MODEL}' is supported")
    vals = {k: _number(path, section, k, where) for k in ("fx", "fy", "cx", "cy")}
    for k in ("width", "height"):
        v = _number(path, section, k, where)
        if v <= 0 or v != int(v):
            raise InputError(path, f"field '{where}.{k}' must be a positive integer, got {section[k]!r}")
        vals[k] = int(v)
    dist = section.get("distortion", [0.0] * 5)
    d = _matrix(path, dist, (5,), f"{where}.distortion")
    if vals["fx"] <= 0 or vals["fy"] <= 0:
        raise InputError(path, f"fields '{where}.fx' and '{where}.fy' must be positive")
    return Camera(vals["fx"], vals["fy"], vals["cx"], vals["cy"], tuple(d), width=vals["width"], height=vals["height"])


def camera_to_dict(camera: Camera) -> dict[str, Any]:
    return {
        "model": CAMERA_MODEL,
        "width": camera.width,
        "height": camera.height,
        "fx": float(camera.fx),
        "fy": float(camera.fy),
        "cx": float(camera.cx),
        "cy": float(camera.cy),
        "distortion": [float(v) for v in camera.distortion],
    }


def extrinsic_from_dict(section: Any, path: Path, where: str = "lidar_to_camera") -> np.ndarray:
    if not isinstance(section, dict):
        raise InputError(path, f"section '{where}' must be a mapping")
    for key in ("rotation", "translation"):
        if key not in section:
            raise InputError(path, f"missing field '{where}.{key}'")
    r = _matrix(path, section["rotation"], (3, 3), f"{where}.rotation")
    t = _matrix(path, section["translation"], (3,), f"{where}.translation")
    if abs(np.linalg.det(r) - 1.0) > 1e-3 or np.abs(r @ r.T - np.eye(3)).max() > 1e-3:
        raise InputError(path, f"field '{where}.rotation' is not a rotation matrix")
    # Re-orthonormalise text-rounded matrices so that they stay on SO(3).
    u, _, vt = np.linalg.svd(r)
    return make_pose(u @ vt, t)


@dataclass
class Calibration:
    """A camera and the LiDAR-to-camera transform (X_cam = R X_lidar + t).

    Either part may be None in a partial initial guess. ``extras`` keeps additional
    keys (uncertainties, provenance) that are written back on save.
    """

    camera: Camera | None
    T_cam_lidar: np.ndarray | None  # noqa: N815 - the project's name for it
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.T_cam_lidar is not None:
            t = np.asarray(self.T_cam_lidar, dtype=np.float64)
            if t.shape != (4, 4):
                raise ValueError(f"T_cam_lidar must be 4x4, got {t.shape}")
            self.T_cam_lidar = t

    @property
    def R(self) -> np.ndarray:  # noqa: N802
        return self.T_cam_lidar[:3, :3]

    @property
    def t(self) -> np.ndarray:
        return self.T_cam_lidar[:3, 3]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.camera is not None:
            out["camera"] = camera_to_dict(self.camera)
        if self.T_cam_lidar is not None:
            out["lidar_to_camera"] = {
                "rotation": [[float(v) for v in row] for row in self.T_cam_lidar[:3, :3]],
                "translation": [float(v) for v in self.T_cam_lidar[:3, 3]],
            }
        for k, v in self.extras.items():
            if k not in out:
                out[k] = v
        return out

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)

    def save(self, path: str | os.PathLike) -> None:
        atomic_write_text(path, self.to_yaml())

    @classmethod
    def from_dict(cls, data: Any, path: str | os.PathLike = "<dict>") -> Calibration:
        path = Path(path)
        if not isinstance(data, dict):
            raise InputError(path, "not a calibration file (expected a YAML mapping at the top level)")
        # "camera: null" alone is as empty as no section at all.
        if data.get("camera") is None and data.get("lidar_to_camera") is None:
            raise InputError(path, "has neither a 'camera' nor a 'lidar_to_camera' section")
        camera = camera_from_dict(data["camera"], path) if data.get("camera") is not None else None
        t = extrinsic_from_dict(data["lidar_to_camera"], path) if data.get("lidar_to_camera") is not None else None
        extras = {k: v for k, v in data.items() if k not in ("camera", "lidar_to_camera")}
        return cls(camera, t, extras)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        path = Path(path)
        return cls.from_dict(read_yaml(path), path)

    def require_complete(self, path: str = "<calibration>") -> Calibration:
        if self.camera is None:
            raise InputError(path, "missing section 'camera'")
        if self.T_cam_lidar is None:
            raise InputError(path, "missing section 'lidar_to_camera'")
        return self
