"""How well the correspondences determine each calibration parameter, in numbers and words.

The joint problem has known near-degeneracies: a rotation about the camera's x/y axes
moves every pixel almost like a shift of the principal point; with all points at one
depth a translation looks like a rotation; a narrow image region leaves the distortion
polynomial (and the focal length, through it) free outside that region. The numbers
(spectrum of the normalised information matrix, parameter correlations, standard
deviations) are reported together with warnings a user can act on.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from camlidar.geometry.camera import PARAM_NAMES, Camera
from camlidar.geometry.transforms import rotvec_to_matrix

ALL_NAMES: tuple[str, ...] = PARAM_NAMES + ("rx", "ry", "rz", "tx", "ty", "tz")

# Thresholds of "poorly determined", in the units a user judges a calibration by.
MIN_CORRESPONDENCES = 200
MIN_PER_PARAMETER = 20
DEPTH_RATIO_MIN = 1.5  # 95th / 5th percentile of inlier depth
COVERAGE_MIN = 0.30  # fraction of a 10x10 grid over the image holding inliers
EXTENT_MIN = 0.40  # inlier extent as a fraction of the image width / height
FOCAL_REL_MAX = 0.01  # σ(f) / f
PP_MAX_PX = 5.0
DIST_MAX_PX = 1.0  # pixel effect of 1σ of a distortion coefficient at the image corner
ROT_MAX_DEG = 0.2
TRANS_MAX_M = 0.05
CORR_MAX = 0.995
COND_MAX = 1e10


def _distortion_pixel_effect(name: str, sigma: float, camera: Camera) -> float:
    """Pixels moved at the farthest image corner by a 1σ change of a distortion coefficient."""
    corners = camera.corner_pixels()
    xd = (corners[:, 0] - camera.cx) / camera.fx
    yd = (corners[:, 1] - camera.cy) / camera.fy
    r = float(np.hypot(xd, yd).max())
    if math.isfinite(camera.r_max):
        r = min(r, camera.r_max)
    f = max(camera.fx, camera.fy)
    power = {"k1": 3, "k2": 5, "k3": 7, "p1": 2, "p2": 2}[name]
    scale = 3.0 if name in ("p1", "p2") else 1.0  # |r² + 2x²| ≤ 3r²
    return sigma * scale * f * r**power


def analyze(
    info_free: np.ndarray,
    cov: np.ndarray,
    free_names: tuple[str, ...],
    *,
    depths: np.ndarray,
    pixels: np.ndarray,
    camera: Camera,
    n_inliers: int,
    n_total: int,
    std: dict[str, float],
) -> dict[str, Any]:
    """Conditioning of the joint problem at its solution.

    ``info_free`` is the information matrix (inverse covariance) over ``free_names``;
    ``cov`` the 15×15 covariance over ALL_NAMES. Returns a dict with ``eigenvalues``
    (of the information matrix normalised to unit diagonal, ascending), ``condition``,
    ``weakest_direction`` (parameter -> component of the eigenvector of the smallest
    eigenvalue), ``correlations`` (free×free matrix), ``strong_correlations`` (pairs
    above 0.95), ``poorly_determined``, ``warnings`` (sentences a user should act on) and
    ``notes`` (near-interchangeable pairs that the data still resolve).
    """
    warnings: list[str] = []
    names = list(free_names)
    m = len(names)
    idx = [ALL_NAMES.index(n) for n in names]
    out: dict[str, Any] = {"names": names, "n_inliers": n_inliers, "n_total": n_total}

    # ---- counts
    if n_inliers < max(MIN_CORRESPONDENCES, MIN_PER_PARAMETER * m):
        warnings.append(
            f"only {n_inliers} inlier correspondences for {m} free parameters: too few for a reliable "
            f"solve (use at least {max(MIN_CORRESPONDENCES, MIN_PER_PARAMETER * m)}, from more frames)"
        )

    # ---- spectrum of the normalised information
    d = np.sqrt(np.clip(np.diag(info_free), 0.0, None))
    ok = d > 0
    eig = np.full(m, 0.0)
    if m and ok.all() and np.all(np.isfinite(info_free)):
        norm = info_free / d[:, None] / d[None, :]
        eig, vec = np.linalg.eigh(norm)
        cond = float(eig[-1] / eig[0]) if eig[0] > 0 else math.inf
        weakest = vec[:, 0]
        out["weakest_direction"] = {n: float(v) for n, v in zip(names, weakest, strict=True)}
        if cond > COND_MAX:
            main = [names[i] for i in np.argsort(-np.abs(weakest))[:3] if abs(weakest[i]) > 0.2]
            warnings.append(
                f"the problem is nearly singular (condition number {cond:.2g}): the data hardly constrain "
                f"the combination of {', '.join(main)}"
            )
    else:
        cond = math.inf
    out["eigenvalues"] = [float(v) for v in eig]
    out["condition"] = cond

    # ---- correlations
    sub = cov[np.ix_(idx, idx)]
    sd = np.sqrt(np.clip(np.diag(sub), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = sub / sd[:, None] / sd[None, :]
    corr = np.nan_to_num(corr)
    out["correlations"] = corr
    strong = []
    for i in range(m):
        for j in range(i + 1, m):
            if abs(corr[i, j]) > 0.95:
                strong.append((names[i], names[j], float(corr[i, j])))
    strong.sort(key=lambda e: -abs(e[2]))
    out["strong_correlations"] = strong

    # ---- geometry of the data
    depths = np.asarray(depths, dtype=np.float64)
    translation_free = any(n in names for n in ("tx", "ty", "tz"))
    intrinsics_free = any(n in names for n in PARAM_NAMES)
    if depths.size >= 2:
        lo, hi = np.percentile(depths, [5, 95])
        out["depth_range_m"] = (float(lo), float(hi))
        if translation_free and lo > 0 and hi / lo < DEPTH_RATIO_MIN:
            warnings.append(
                f"the inlier points lie at nearly one depth ({lo:.1f}-{hi:.1f} m): without parallax the "
                f"translation cannot be told apart from the rotation"
                + (" and the principal point/focal length" if intrinsics_free else "")
                + "; add points at other distances (near ground, far structure)"
            )
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if pixels.shape[0] >= 1 and camera.width > 0 and camera.height > 0:
        gx = np.clip((pixels[:, 0] + 0.5) / camera.width * 10, 0, 9).astype(int)
        gy = np.clip((pixels[:, 1] + 0.5) / camera.height * 10, 0, 9).astype(int)
        coverage = len(np.unique(gx * 10 + gy)) / 100.0
        u_lo, u_hi = np.percentile(pixels[:, 0], [2, 98])
        v_lo, v_hi = np.percentile(pixels[:, 1], [2, 98])
        ext_u = (u_hi - u_lo) / camera.width
        ext_v = (v_hi - v_lo) / camera.height
        out["image_coverage"] = coverage
        if intrinsics_free and (coverage < COVERAGE_MIN or ext_u < EXTENT_MIN or ext_v < EXTENT_MIN):
            warnings.append(
                f"the inliers cover only {100 * coverage:.0f} % of the image (u {u_lo:.0f}-{u_hi:.0f}, "
                f"v {v_lo:.0f}-{v_hi:.0f} px): the distortion and the focal length are poorly determined "
                f"outside that region; use frames with structure across the whole image"
            )

    # ---- parameters whose standard deviation is too large to be useful
    poor = []
    for n in names:
        s = std.get(n, math.nan)
        if not math.isfinite(s):
            poor.append(f"{n} (undetermined)")
        elif n in ("fx", "fy") and s > FOCAL_REL_MAX * getattr(camera, n):
            poor.append(f"{n} (±{s:.3g} px, {100 * s / getattr(camera, n):.2g} %)")
        elif n in ("cx", "cy") and s > PP_MAX_PX:
            poor.append(f"{n} (±{s:.3g} px)")
        elif n in ("k1", "k2", "k3", "p1", "p2") and _distortion_pixel_effect(n, s, camera) > DIST_MAX_PX:
            poor.append(f"{n} (±{s:.3g}, ≈{_distortion_pixel_effect(n, s, camera):.2g} px at the corner)")
        elif n in ("rx", "ry", "rz") and math.degrees(s) > ROT_MAX_DEG:
            poor.append(f"{n} (±{math.degrees(s):.3g}°)")
        elif n in ("tx", "ty", "tz") and s > TRANS_MAX_M:
            poor.append(f"{n} (±{100 * s:.3g} cm)")
    out["poorly_determined"] = poor
    if poor:
        warnings.append("poorly determined by the data: " + ", ".join(poor))
    # Near-interchangeable pairs are normal for this model (a small rotation about the
    # camera's y axis moves pixels almost like cx): they are notes, and become warnings
    # only when one of the pair is also poorly determined.
    notes: list[str] = []
    poor_names = {p.split(" ")[0] for p in poor}
    for a, b, c in strong:
        if abs(c) > CORR_MAX:
            text = f"{a} and {b} are {100 * abs(c):.1f} % correlated: the data barely tell them apart"
            (warnings if (a in poor_names or b in poor_names) else notes).append(text)
    out["notes"] = notes
    out["warnings"] = warnings
    return out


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
    """A sentence for the weakest of the two couplings, or None when both are told apart."""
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
            f"and its error appears as extrinsic rotation (the overlay can look right while both are off)")
