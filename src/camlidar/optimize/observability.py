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

from camlidar.errors import FEW_CORRESPONDENCES, POORLY_DETERMINED, Coded
from camlidar.geometry.camera import Camera
from camlidar.params import ALL, DISTORTION, FOCAL, INTRINSICS, PRINCIPAL_POINT, ROTATION, TRANSLATION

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
    """Pixels moved at the farthest image corner by a 1σ change of a distortion coefficient.

    Not yet the report's measure (camlidar.metrics.sigma_pixel_effect, 2 px over the border):
    judged per coefficient that one flags correlated k2, k3 of the exact synthetic problem of
    tests/optimize/test_joint.py (4.4 / 3 px), and judged jointly at the solution's lens it
    reads 0.25 px where the lens went wild on a narrow patch (5e7 px at the true lens).
    """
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
    ``cov`` the 15×15 covariance over :data:`camlidar.params.ALL`. Returns a dict with ``eigenvalues``
    (of the information matrix normalised to unit diagonal, ascending), ``condition``,
    ``weakest_direction`` (parameter -> component of the eigenvector of the smallest
    eigenvalue), ``correlations`` (free×free matrix), ``strong_correlations`` (pairs
    above 0.95), ``poorly_determined``, ``warnings`` (sentences a user should act on) and
    ``notes`` (near-interchangeable pairs that the data still resolve).
    """
    warnings: list[str] = []
    names = list(free_names)
    out: dict[str, Any] = {"names": names, "n_inliers": n_inliers, "n_total": n_total}
    _check_counts(n_inliers, len(names), warnings)
    _spectrum(info_free, names, out, warnings)
    strong = _correlations(cov, names, out)
    _depth_spread(depths, names, out, warnings)
    _image_coverage(pixels, camera, names, out, warnings)
    poor = _poorly_determined(names, std, camera)
    out["poorly_determined"] = poor
    if poor:
        warnings.append(Coded("poorly determined by the data: " + ", ".join(poor), POORLY_DETERMINED))
    out["notes"] = _correlation_notes(strong, poor, warnings)
    out["warnings"] = warnings
    return out


def _check_counts(n_inliers: int, m: int, warnings: list[str]) -> None:
    if n_inliers < max(MIN_CORRESPONDENCES, MIN_PER_PARAMETER * m):
        warnings.append(Coded(
            f"only {n_inliers} inlier correspondences for {m} free parameters: too few for a reliable "
            f"solve (use at least {max(MIN_CORRESPONDENCES, MIN_PER_PARAMETER * m)}, from more frames)",
            FEW_CORRESPONDENCES))


def _spectrum(info_free: np.ndarray, names: list[str], out: dict[str, Any], warnings: list[str]) -> None:
    """Eigenvalues and condition of the information normalised to unit diagonal, its weakest direction."""
    m = len(names)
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


def _correlations(cov: np.ndarray, names: list[str], out: dict[str, Any]) -> list[tuple[str, str, float]]:
    """The free parameters' correlation matrix (into ``out``) and the pairs above 0.95, strongest first."""
    m = len(names)
    idx = [ALL.index(n) for n in names]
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
    return strong


def _depth_spread(depths: np.ndarray, names: list[str], out: dict[str, Any], warnings: list[str]) -> None:
    depths = np.asarray(depths, dtype=np.float64)
    translation_free = any(n in names for n in TRANSLATION)
    intrinsics_free = any(n in names for n in INTRINSICS)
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


def _image_coverage(pixels: np.ndarray, camera: Camera, names: list[str], out: dict[str, Any],
                    warnings: list[str]) -> None:
    intrinsics_free = any(n in names for n in INTRINSICS)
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


def _poorly_determined(names: list[str], std: dict[str, float], camera: Camera) -> list[str]:
    """Parameters whose standard deviation is too large to be useful, with it in report units."""
    poor = []
    for n in names:
        s = std.get(n, math.nan)
        if not math.isfinite(s):
            poor.append(f"{n} (undetermined)")
        elif n in FOCAL and s > FOCAL_REL_MAX * getattr(camera, n):
            poor.append(f"{n} (±{s:.3g} px, {100 * s / getattr(camera, n):.2g} %)")
        elif n in PRINCIPAL_POINT and s > PP_MAX_PX:
            poor.append(f"{n} (±{s:.3g} px)")
        elif n in DISTORTION and _distortion_pixel_effect(n, s, camera) > DIST_MAX_PX:
            poor.append(f"{n} (±{s:.3g}, ≈{_distortion_pixel_effect(n, s, camera):.2g} px at the corner)")
        elif n in ROTATION and math.degrees(s) > ROT_MAX_DEG:
            poor.append(f"{n} (±{math.degrees(s):.3g}°)")
        elif n in TRANSLATION and s > TRANS_MAX_M:
            poor.append(f"{n} (±{100 * s:.3g} cm)")
    return poor


def _correlation_notes(strong: list[tuple[str, str, float]], poor: list[str], warnings: list[str]) -> list[str]:
    """Near-interchangeable pairs as notes; a warning (appended) when one of the pair is also poorly determined.

    They are normal for this model (a small rotation about the camera's y axis moves pixels
    almost like cx), so they stay notes unless the data also leave one of them loose.
    """
    notes: list[str] = []
    poor_names = {p.split(" ")[0] for p in poor}
    for a, b, c in strong:
        if abs(c) > CORR_MAX:
            text = f"{a} and {b} are {100 * abs(c):.1f} % correlated: the data barely tell them apart"
            (warnings if (a in poor_names or b in poor_names) else notes).append(text)
    return notes
