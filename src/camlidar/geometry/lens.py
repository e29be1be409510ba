"""How far a lens lets its intrinsics mimic a small turn of the camera (the principal point's coupling).

A rotation of the camera about its y (yaw) or x (pitch) axis moves every pixel almost like
a shift of the principal point; how well the two are told apart depends on the lens alone,
not on the data. These functions measure it on a grid of rays and say it in words; both the
initialization and the joint solve's observability analysis use them.
"""

from __future__ import annotations

import math

import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import rotvec_to_matrix

# A rotation that the intrinsics can mimic to within this many pixels RMS per degree leaves
# the principal point to priors and noise (KITTI's 1242×375 lens: 0.27 px/° about y; a
# 1920×1200 wide lens: 2.1 px/°). See benchmarks/pp_rotation_coupling.py.
COUPLING_WEAK_PX_PER_DEG = 0.5


def grid_rays(camera: Camera, grid: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of a ``grid`` × ``grid`` pattern spanning the image (corners included) and their rays,
    where the lens does not fold."""
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, grid), np.linspace(0, camera.height - 1, grid))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    rays, ok = camera.unproject(uv, return_valid=True)
    return uv[ok], rays[ok]


def refit_lens(camera: Camera, rays: np.ndarray, uv: np.ndarray, free: list[int] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The ``free`` intrinsics (default all nine; the others as in ``camera``) that best map ``rays`` to ``uv``.

    Returns the parameters (9,) and the residuals (K,2) in pixels.
    """
    # Deferred: scipy.optimize takes ~1.4 s to import on top of this module's numpy (measured
    # with -X importtime), and camlidar.optimize.joint, which needs numpy only, reaches this module.
    from scipy.optimize import least_squares

    base = camera.params.copy()
    idx = list(range(len(base))) if free is None else list(free)

    def res(q):
        p = base.copy()
        p[idx] = q
        return (camera.with_params(p).project(rays)[0] - uv).ravel()

    sol = least_squares(res, base[idx], x_scale="jac")
    base[idx] = sol.x
    return base, sol.fun.reshape(-1, 2)


def rotation_pp_coupling(camera: Camera, angle_deg: float = 0.5, grid: int = 24) -> dict[str, dict[str, float]]:
    """How well a rotation of the camera about its y (yaw) and x (pitch) axes is told from its intrinsics.

    The camera is turned by ``angle_deg`` and all nine intrinsics are re-fitted to the same
    rays (:func:`grid_rays`): the principal-point shift that absorbs the turn and what is left
    of it (RMS over the image), both per degree; empty when the lens folds over most of the
    image. The lens alone decides this, whatever the data: the residual is the only trace a yaw
    or pitch leaves that a principal-point error cannot.
    """
    uv, rays = grid_rays(camera, grid)
    out: dict[str, dict[str, float]] = {}
    if len(uv) < 2 * len(camera.params):  # a lens folding over most of the image: nothing to measure
        return out
    for axis, name, pp in ((1, "yaw", 2), (0, "pitch", 3)):
        rv = np.zeros(3)
        rv[axis] = math.radians(angle_deg)
        params, r = refit_lens(camera, rays @ rotvec_to_matrix(rv).T, uv)
        out[name] = {"pp_shift_px_per_deg": float((params[pp] - camera.params[pp]) / angle_deg),
                     "residual_rms_px_per_deg": float(np.sqrt(np.mean(np.sum(r**2, axis=1))) / angle_deg)}
    return out


def coupling_warning(coupling: dict[str, dict[str, float]]) -> str | None:
    """A sentence for the weakest of the two couplings, or None when both are told apart, with
    the one remedy no drive gives: a camera known from elsewhere, held (the six drives of
    benchmarks/results_real_camera.md with their true camera given alone: rotation 0.02-0.12 deg,
    against 0.17-1.28 deg with the camera estimated, benchmarks/results_real.md)."""
    if not coupling:
        return None
    name = min(coupling, key=lambda k: coupling[k]["residual_rms_px_per_deg"])
    c = coupling[name]
    if c["residual_rms_px_per_deg"] >= COUPLING_WEAK_PX_PER_DEG:
        return None
    pp = "cx" if name == "yaw" else "cy"
    shift = abs(c["pp_shift_px_per_deg"])
    return (f"on this lens a {shift:.0f} px error of {pp} looks like a 1° {name} of the extrinsic to within "
            f"{c['residual_rms_px_per_deg']:.2f} px over the image: the principal point is weakly determined "
            f"and its error appears as extrinsic rotation (the overlay can look right while both are off); "
            f"a camera known from elsewhere, given alone as known (calibrate --init FILE with a camera section), "
            f"takes it out")
