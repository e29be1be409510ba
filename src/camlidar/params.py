"""The calibration's parameter vocabulary: names, groups and units, defined once.

Every module that names a parameter (the joint solve, the observability analysis, the
report, the evaluation tables, the log) takes it from here. Order: the camera's
parameter vector [fx, fy, cx, cy, k1, k2, p1, p2, k3] (OpenCV's distortion order), then
the extrinsic as a rotation vector (rad, left perturbation of T_cam_lidar) and a
translation (m).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from camlidar.errors import CamlidarError

FOCAL: tuple[str, ...] = ("fx", "fy")
PRINCIPAL_POINT: tuple[str, ...] = ("cx", "cy")
PINHOLE: tuple[str, ...] = FOCAL + PRINCIPAL_POINT
DISTORTION: tuple[str, ...] = ("k1", "k2", "p1", "p2", "k3")
INTRINSICS: tuple[str, ...] = PINHOLE + DISTORTION
ROTATION: tuple[str, ...] = ("rx", "ry", "rz")
TRANSLATION: tuple[str, ...] = ("tx", "ty", "tz")
EXTRINSICS: tuple[str, ...] = ROTATION + TRANSLATION
ALL: tuple[str, ...] = INTRINSICS + EXTRINSICS
# A principal-point shift moves the image as a rotation about the other image axis does:
# the rotation each principal-point component trades against.
PP_ROTATION: dict[str, str] = {"cx": "ry", "cy": "rx"}
# Every search over the extrinsic's translation (the SfM-to-scan registration's starts, the
# edge search) stays within this of the LiDAR in every axis: real rigs put the LiDAR 0.3-1.5 m
# from the camera. Unbounded, the edge search on KITTI drive 0000's failed result (focal length
# 2x too long) walked 6.5 m.
MAX_LEVER_ARM_M = 2.0

# Names a user or a stage may give for a set of parameters (``--free``, a stage's limits).
GROUPS: dict[str, tuple[str, ...]] = {
    "all": ALL,
    "joint": ALL,
    "intrinsics": INTRINSICS,
    "intrinsic": INTRINSICS,
    "extrinsics": EXTRINSICS,
    "extrinsic": EXTRINSICS,
    "pose": EXTRINSICS,
    "focal": FOCAL,
    "principal_point": PRINCIPAL_POINT,
    "distortion": DISTORTION,
    "rotation": ROTATION,
    "translation": TRANSLATION,
}

# Internal units (metres and radians inside; degrees only in reports, see report.model.REPORT_UNITS).
UNITS_NOTE = "fx..cy px; k1..k3 unitless; rx, ry, rz rad (left perturbation); tx, ty, tz m"


def expand(free: str | Iterable[str]) -> list[str]:
    """Parameter names, in canonical order, of a group name, a '+'/',' list or an iterable of
    names and groups (``"extrinsics"``, ``"fx,cx,rotation"``, ``["focal", "tz"]``)."""
    if isinstance(free, str):
        tokens = [t.strip() for t in free.replace(",", "+").split("+") if t.strip()]
    else:
        tokens = [str(t).strip() for t in free]
    chosen: set[str] = set()
    for tok in tokens:
        key = tok.lower()
        names = GROUPS.get(key, (key,))
        for n in names:
            if n not in ALL:
                raise CamlidarError(f"unknown parameter or group '{tok}': use {', '.join(ALL)} or "
                                    f"{', '.join(GROUPS)}")
            chosen.add(n)
    return [n for n in ALL if n in chosen]


def describe(names: Iterable[str]) -> str:
    """The shortest group name for a set of parameters ('all', 'extrinsics', ...) or a '+' list."""
    s = set(names)
    for key in ("all", "intrinsics", "extrinsics", "rotation", "translation", "focal", "principal_point",
                "distortion"):
        if s == set(GROUPS[key]):
            return key
    return "+".join(n for n in ALL if n in s)


def as_dict(values: np.ndarray | Iterable[float], names: tuple[str, ...] = ALL) -> dict[str, float]:
    """{name: float} for a parameter vector in the given order."""
    return dict(zip(names, (float(v) for v in values)))


def parse_distortion(text: str, option: str = "--distortion") -> tuple[float, float, float, float, float]:
    """'k1,k2,p1,p2,k3' (fewer values: the rest are zero), in the order of :data:`DISTORTION`."""
    message = f"{option} '{text}': expected up to five numbers 'k1,k2,p1,p2,k3'"
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise CamlidarError(message) from None
    if not 1 <= len(vals) <= 5:
        raise CamlidarError(message)
    vals += [0.0] * (5 - len(vals))
    return (vals[0], vals[1], vals[2], vals[3], vals[4])
