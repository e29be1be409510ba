"""Bundle adjustment on LiDAR surfaces: intrinsics and extrinsic from SfM tracks and scans.

SfM alone leaves the intrinsics weakly determined under forward motion, and its model of
the scene inherits their error (a focal length 1 % off stretches depth against width by
1 %), which biases any registration of that model to the LiDAR. Here the camera poses are
not free: camera k sits at ``T_world_lidar,k · X^-1`` with the LiDAR odometry's metric poses,
so the scale is fixed and the unknowns are the intrinsics, X = T_cam_lidar and the track
points. Each track point must re-project onto its observed pixels (Cauchy, 1 px) and lie on
the LiDAR surface it is nearest to (point-to-plane, Cauchy, a few cm); the surfaces pin the
points' depths, so the focal length, the principal point and the translation are all
determined, also on straight drives. Associations are redone between solves (shrinking
gates); the spread of the result is measured by solving again on each half of the frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, make_pose, matrix_to_rotvec, rotation_angle, rotvec_to_matrix, skew
from camlidar.init.handeye import MAX_RIG_TRANSLATION_M
from camlidar.init.sfm_checks import plausibility_problems
from camlidar.init.structure import LocalMap
from camlidar.init.surface_priors import (
    FREE_INTRINSICS,
    HELD_INTRINSICS,
    ROT_PRIOR_FLOOR_DEG,
    TANGENTIAL_PRIOR,
    SurfacePriors,
    pp_frame_rotation,
)

SIGMA_PX = 1.0
SIGMA_SURFACE_M = 0.03
GATES_M = (0.3, 0.2, 0.1)
MAX_TRANS_ERROR = 0.05  # metres: a translation component is claimed below this estimated error
# Halves 1 deg apart still put the whole solution within ~0.5 deg, and refusing the adjustment
# falls back to the motion alone (61 cm off on the small simulated drive of the initialize
# test, where the halves' spread moves between 0.4 and 0.6 deg from run to run).
MAX_ROT_SPREAD_DEG = 1.0
MAX_FOCAL_SPREAD = 0.01
MAX_ROT_CHANGE_DEG = 5.0  # from the motion alignment's rotation
# Real lenses keep p1, p2 within a few 1e-3 (KITTI's cameras: 1e-3 and below).
MAX_USUAL_TANGENTIAL = 0.01
SLIDE_CHI2: float | None = 16.0  # a track whose residuals trend with time by more is left out (_sliding)


@dataclass
class SurfaceBAResult:
    camera: Camera
    T_cam_lidar: np.ndarray
    n_points: int
    n_observations: int
    n_on_surface: int
    median_reprojection_px: float
    median_surface_m: float
    translation_spread_m: np.ndarray  # (3,) |difference| of the two halves, camera axes
    rotation_spread_deg: float
    focal_spread: float  # relative
    warnings: list[str] = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)

    @property
    def translation_error_m(self) -> np.ndarray:
        """Estimated error per camera axis: two independent halves disagree by about twice it."""
        return self.translation_spread_m / 2

    @property
    def translation_claimed(self) -> np.ndarray:
        return self.translation_error_m < MAX_TRANS_ERROR


@dataclass
class _Problem:
    frames: np.ndarray  # (F,) frame indices
    w_from_l: np.ndarray  # (F,4,4) LiDAR world poses
    obs_f: np.ndarray  # (O,) row into frames
    obs_p: np.ndarray  # (O,) point index
    obs_xy: np.ndarray  # (O,2)
    n_points: int
    obs_on: np.ndarray | None = None  # (O,) False: observation left out (its track slides)

    def __post_init__(self):
        self.l_from_w = np.array([invert(w) for w in self.w_from_l])
        if self.obs_on is None:
            self.obs_on = np.ones(len(self.obs_f), dtype=bool)


def _observed(prob: _Problem) -> np.ndarray:
    """Points with at least one observation still in (bool (M,))."""
    return np.bincount(prob.obs_p, weights=prob.obs_on, minlength=prob.n_points) > 0


def _first_rows(prob: _Problem) -> np.ndarray:
    """For each track point, the row of the first frame that observes it (its reference frame)."""
    ref = np.full(prob.n_points, -1)
    for r in range(len(prob.frames) - 1, -1, -1):
        ref[prob.obs_p[prob.obs_f == r]] = r
    return ref


def _tracks(sfm, frames: list[int], rng: np.random.Generator, max_points: int, min_views: int = 2,
            max_error_px: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observations (frame row, SfM point index, pixel) of points seen in >= min_views frames."""
    f_l, p_l, xy_l = [], [], []
    for r, k in enumerate(frames):
        idx, xy = sfm.observations[k]
        f_l.append(np.full(len(idx), r))
        p_l.append(idx)
        xy_l.append(xy)
    obs_f, obs_p, obs_xy = np.concatenate(f_l), np.concatenate(p_l), np.concatenate(xy_l)
    views = np.bincount(obs_p, minlength=len(sfm.points))
    good = views >= min_views
    if sfm.point_errors is not None:
        good &= sfm.point_errors < max_error_px
    pts = np.nonzero(good)[0]
    if len(pts) > max_points:
        pts = np.sort(rng.choice(pts, max_points, replace=False))
    keep = np.isin(obs_p, pts)
    return obs_f[keep], obs_p[keep], obs_xy[keep], pts


@dataclass
class _State:
    camera: Camera
    R: np.ndarray
    t: np.ndarray
    points: np.ndarray  # (M,3) LiDAR world


@dataclass
class _Surfaces:
    q: np.ndarray  # (M,3) nearest flat LiDAR point (world)
    n: np.ndarray  # (M,3) its normal (world)
    ok: np.ndarray  # (M,) bool


def _residuals(prob: _Problem, st: _State, surf: _Surfaces, pri: SurfacePriors, jac: bool):
    """Whitened residuals (observations (O,2), surfaces (M,), priors) and, with ``jac``, their blocks."""
    lw = prob.l_from_w[prob.obs_f]
    xl = np.einsum("oij,oj->oi", lw[:, :3, :3], st.points[prob.obs_p]) + lw[:, :3, 3]
    xc = xl @ st.R.T + st.t
    if jac:
        uv, valid, j_pt, j_in = st.camera.project_with_jacobians(xc)
    else:
        uv, valid = st.camera.project(xc)
    valid = valid & prob.obs_on
    r_o = np.where(valid[:, None], (uv - prob.obs_xy) / SIGMA_PX, 0.0)
    r_s = np.where(surf.ok, np.einsum("ij,ij->i", st.points - surf.q, surf.n) / SIGMA_SURFACE_M, 0.0)
    r_pp, j_pri = pri.residuals(st.camera, st.R)
    if not jac:
        return r_o, r_s, r_pp, valid
    j_pt = j_pt * valid[:, None, None] / SIGMA_PX
    j_g = np.concatenate([j_in[:, :, list(pri.free)] * valid[:, None, None] / SIGMA_PX,
                          -(j_pt @ skew(xl @ st.R.T)), j_pt], axis=2)  # (O,2,G)
    j_p = j_pt @ (st.R[None] @ lw[:, :3, :3])  # (O,2,3)
    return r_o, r_s, r_pp, valid, j_g, j_p, j_pri


def _robust_cost(r_o, r_s, r_pp) -> float:
    return float(np.log1p(np.einsum("ij,ij->i", r_o, r_o)).sum() + np.log1p(r_s**2).sum() + (r_pp**2).sum())


def _apply(st: _State, dg: np.ndarray, dp: np.ndarray, free: tuple[int, ...]) -> _State:
    params = st.camera.params.copy()
    g = len(free)
    params[list(free)] += dg[:g]
    return _State(st.camera.with_params(params), rotvec_to_matrix(dg[g:g + 3]) @ st.R, st.t + dg[g + 3:g + 6],
                  st.points + dp)


def _per_point_rows(x: np.ndarray) -> np.ndarray:
    """(M,G,3) per-point blocks side by side as one (G,3M) matrix: sums over the points become one product."""
    return x.transpose(1, 0, 2).reshape(x.shape[1], -1)


def _lm(prob: _Problem, st: _State, surf: _Surfaces, pri: SurfacePriors, iterations: int = 30
        ) -> tuple[_State, np.ndarray]:
    """Levenberg-Marquardt with the points eliminated (Schur complement), Cauchy by reweighting.

    Returns the state and the covariance of the global parameters (free intrinsics, rotation,
    translation; unit-variance scale).

    The sums are matrix products (the per-point ones one sparse product), not three-operand
    einsums and np.add.at: on the demo drive's adjustment 47.8 s -> 18.7 s, the camera the same
    within 5e-11 and the extrinsic within 1e-13.
    """
    m = prob.n_points
    lam = 1e-3
    cost = _robust_cost(*_residuals(prob, st, surf, pri, jac=False)[:3])
    ng = len(pri.free) + 6
    cov = np.full((ng, ng), np.nan)
    n_obs = len(prob.obs_p)
    to_point = sparse.csr_matrix((np.ones(n_obs), (prob.obs_p, np.arange(n_obs))), shape=(m, n_obs))
    for _ in range(iterations):
        r_o, r_s, r_pp, valid, j_g, j_p, j_pri = _residuals(prob, st, surf, pri, jac=True)
        w_o = 1.0 / (1.0 + np.einsum("ij,ij->i", r_o, r_o))  # Cauchy IRLS weight of each 2-D residual
        w_s = 1.0 / (1.0 + r_s**2)
        jw_g, jw_p = j_g * w_o[:, None, None], j_p * w_o[:, None, None]
        a = jw_g.reshape(-1, ng).T @ j_g.reshape(-1, ng)
        a += j_pri.T @ j_pri
        g = jw_g.reshape(-1, ng).T @ r_o.reshape(-1) + j_pri.T @ r_pp
        bo = jw_g.transpose(0, 2, 1) @ j_p  # (O,G,3)
        co = jw_p.transpose(0, 2, 1) @ j_p  # (O,3,3)
        c = (to_point @ co.reshape(n_obs, 9)).reshape(m, 3, 3)
        b = (to_point @ bo.reshape(n_obs, ng * 3)).reshape(m, ng, 3)
        gp = to_point @ (jw_p.transpose(0, 2, 1) @ r_o[:, :, None])[:, :, 0]
        ns = surf.n / SIGMA_SURFACE_M
        c += (w_s * surf.ok)[:, None, None] * (ns[:, :, None] * ns[:, None, :])
        gp += (w_s * surf.ok * r_s)[:, None] * ns
        c += 1e-9 * np.eye(3)  # points seen nowhere valid
        improved = False
        b_rows = _per_point_rows(b)
        for _try in range(8):
            cd = c + lam * np.einsum("mii->mi", c)[:, :, None] * np.eye(3)
            ad = a + lam * np.diag(np.diag(a))
            cinv = np.linalg.inv(cd)
            bc_rows = _per_point_rows(b @ cinv)
            s_mat = ad - bc_rows @ b_rows.T  # the Schur complement of the points
            rhs = g - bc_rows @ gp.reshape(-1)
            dg = -np.linalg.solve(s_mat, rhs)
            dp = -(cinv @ (gp + b.transpose(0, 2, 1) @ dg)[:, :, None])[:, :, 0]
            new = _apply(st, dg, dp, pri.free)
            new_cost = _robust_cost(*_residuals(prob, new, surf, pri, jac=False)[:3])
            if np.isfinite(new_cost) and new_cost < cost:
                st, lam, improved = new, max(lam / 3, 1e-7), True
                break
            lam *= 5
        if not improved or (cost - new_cost) < 1e-6 * cost:
            if improved:
                cost = new_cost
            break
        cost = new_cost
    # Covariance of the globals at the solution (no damping).
    try:
        cinv = np.linalg.inv(c)
        s_mat = a - _per_point_rows(b @ cinv) @ b_rows.T
        cov = np.linalg.inv(s_mat)
    except np.linalg.LinAlgError:
        pass
    return st, cov


def _associate(pts_w: np.ndarray, ref_row: np.ndarray, prob: _Problem, maps: dict[int, LocalMap],
               gate: float) -> _Surfaces:
    """Nearest flat LiDAR point (world) and its normal for each track point, in its reference frame's map.

    The nearest point may be up to 3 gates away (scan rings are sparse); the point must be
    within ``gate`` of its plane.
    """
    q = np.zeros_like(pts_w)
    nrm = np.zeros_like(pts_w)
    ok = np.zeros(len(pts_w), dtype=bool)
    for r in np.unique(ref_row):
        sel = np.nonzero(ref_row == r)[0]
        w = prob.w_from_l[r]
        lm = maps[int(prob.frames[r])]
        pl = (pts_w[sel] - w[:3, 3]) @ w[:3, :3]
        d, j = lm.tree.query(pl, distance_upper_bound=3 * gate)
        good = np.isfinite(d)
        jj = np.where(good, j, 0)
        plane = np.abs(np.einsum("ij,ij->i", pl - lm.points[jj], lm.normals[jj]))
        good &= plane < gate
        jj = jj[good]
        q[sel[good]] = lm.points[jj] @ w[:3, :3].T + w[:3, 3]
        nrm[sel[good]] = lm.normals[jj] @ w[:3, :3].T
        ok[sel[good]] = True
    return _Surfaces(q, nrm, ok)


def _sliding(prob: _Problem, st: _State, surf: _Surfaces, pri: SurfacePriors, min_views: int = 4) -> np.ndarray:
    """Track points whose re-projection residuals trend with time (bool (M,)).

    A fixed scene point leaves residuals that scatter about zero in every frame; a feature that
    slides over the scene as the camera moves (an occlusion junction, a reflection) leaves a
    residual that grows along the track. Per point, the slope of each residual component against
    the frame index and its standard error from the measured noise; a chi-square (2 dof) over
    SLIDE_CHI2 marks it.
    """
    r_o, _, _, valid = _residuals(prob, st, surf, pri, jac=False)
    m = prob.n_points
    if not valid.any():
        return np.zeros(m, dtype=bool)
    noise = 1.4826 * float(np.median(np.abs(r_o[valid])))
    k = prob.frames[prob.obs_f].astype(np.float64)
    w = valid.astype(np.float64)
    n = np.bincount(prob.obs_p, weights=w, minlength=m)
    k_mean = np.bincount(prob.obs_p, weights=w * k, minlength=m) / np.maximum(n, 1)
    dk = (k - k_mean[prob.obs_p]) * w
    sxx = np.bincount(prob.obs_p, weights=dk * dk, minlength=m)
    chi2 = np.zeros(m)
    for c in (0, 1):
        sxy = np.bincount(prob.obs_p, weights=dk * r_o[:, c], minlength=m)
        slope = sxy / np.maximum(sxx, 1e-12)
        chi2 += slope**2 * sxx / max(noise, 1e-6) ** 2
    return (n >= min_views) & (sxx > 0) & (chi2 > SLIDE_CHI2)


def _run(prob: _Problem, maps, st: _State, ref_row: np.ndarray, gates, pri: SurfacePriors):
    surf = None
    cov = np.full((len(pri.free) + 6,) * 2, np.nan)
    for gate in gates:
        surf = _associate(st.points, ref_row, prob, maps, gate)
        surf.ok &= _observed(prob)
        st, cov = _lm(prob, st, surf, pri)
        if SLIDE_CHI2 is not None:
            bad = _sliding(prob, st, surf, pri)
            if bad.any():
                prob.obs_on &= ~bad[prob.obs_p]
                surf.ok &= ~bad
                st, cov = _lm(prob, st, surf, pri)
    r_o, r_s, r_pri, valid = _residuals(prob, st, surf, pri, jac=False)
    rep = np.linalg.norm(r_o[valid], axis=1) * SIGMA_PX
    surf_res = np.abs(r_s[surf.ok]) * SIGMA_SURFACE_M
    stats = {"median_reprojection_px": float(np.median(rep)) if len(rep) else float("nan"),
             "median_surface_m": float(np.median(surf_res)) if len(surf_res) else float("nan"),
             "on_surface": int(surf.ok.sum()), "cost": _robust_cost(r_o, r_s, r_pri),
             "sliding_points": int(prob.n_points - _observed(prob).sum())}
    return st, cov, stats


def unusual_lens_warnings(camera: Camera) -> list[str]:
    """Plain-language warnings for a lens the adjustment may have bent to fit something else."""
    p1, p2 = camera.distortion[2:4]
    if max(abs(p1), abs(p2)) <= MAX_USUAL_TANGENTIAL:
        return []
    # Seen on a simulated pinhole drive with a 32-beam LiDAR: p1 0.013 (true 0) with cy 15 px
    # and the camera 24 cm too low, both halves of the frames agreeing (results_calibrate.md).
    return [f"the surface adjustment gave a tangential distortion p1 = {p1:.4f}, p2 = {p2:.4f}, about ten "
            "times what real lenses show: it may have traded it against the principal point's cy and the "
            "camera's height (check the overlays, or give an initial camera)"]


def lidar_bundle_adjust(
    sfm,
    maps: dict[int, LocalMap],
    lidar_poses: np.ndarray,
    camera: Camera,
    T_cam_lidar: np.ndarray,  # noqa: N803
    scale: float,
    rotation_prior: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    max_points: int = 3000,
    seed: int = 0,
    principal_point_determined: bool = True,
    lateral_scale: float = 1.0,
    tangential_prior: float | None = TANGENTIAL_PRIOR,
    hold_camera: bool = False,
) -> SurfaceBAResult:
    """Refine ``camera`` (fx fy cx cy k1 k2 p1 p2 k3) and ``T_cam_lidar`` on the SfM tracks and LiDAR surfaces.

    ``lidar_poses`` (N,4,4) LiDAR world poses at the image times of all frames; ``maps`` the
    local maps of the registered frames; ``T_cam_lidar`` and ``scale`` (metres per SfM
    unit) a starting registration of the SfM model (:func:`camlidar.init.structure.align_structure`).
    ``rotation_prior`` (R, std (3,) radians, principal axes (3,3) rows in the camera frame):
    the motion alignment's rotation and its uncertainty become a prior (a principal-point
    shift and a small rotation look alike to distant points, so the surfaces alone leave
    that pair weakly determined).

    ``principal_point_determined``: whether the drive's motion lets the surfaces fix the
    principal point (False on a straight drive). Where it does, the prior is coupled to it: the
    motion alignment measured the rotation of SfM's camera frame, which SfM's principal-point
    error turns (:func:`pp_frame_rotation`), so the prior holds R together with the principal
    point as SfM had them; as the adjustment moves the principal point, the prior's rotation
    moves with it and the surfaces decide the pair. On the cached inputs of ten simulated
    drives with turns: rotation 0.38 -> 0.19 deg, principal point within 5 px on 8 of 10
    instead of 4; on a straight drive the pair wanders coupled (3.0 deg against 2.1), so the
    prior holds R alone there (benchmarks/results_init.md, session 8). Where it does not, the
    two halves of the frames are compared on the rotation with their principal points'
    difference folded in (:func:`halves_rotation_spread_deg`), not on the rotation alone.

    ``tangential_prior``: 1-sigma of p1, p2 about zero (see
    :data:`camlidar.init.surface_priors.TANGENTIAL_PRIOR`; None: no prior).

    ``hold_camera``: ``camera`` is known (the user's): only the extrinsic and the points are
    adjusted, and the result's camera is ``camera`` itself.

    ``lateral_scale``: the m of the registration's focal-length scan
    (:data:`camlidar.init.structure.FOCAL_SCAN`): the SfM points start with x, y times m in their
    camera's frame (``camera`` should then have SfM's focal length over m).
    """
    rng = np.random.default_rng(seed)
    frames = [k for k in sorted(sfm.poses) if k in maps]
    prob, pts_idx = _problem(sfm, frames, lidar_poses, rng, max_points)
    ref_row = _first_rows(prob)
    pts_w = _start_points(sfm, prob, pts_idx, ref_row, T_cam_lidar, scale, lateral_scale)
    if rotation_prior is None:
        rotation_prior = (np.asarray(T_cam_lidar, float)[:3, :3], np.full(3, np.deg2rad(5.0)), np.eye(3))
    r_pri, std, axes = (np.asarray(v, float) for v in rotation_prior)
    whiten = np.diag(1.0 / np.maximum(std, np.deg2rad(ROT_PRIOR_FLOOR_DEG))) @ axes
    pri = SurfacePriors(np.array([camera.cx, camera.cy]), r_pri, whiten, principal_point_determined,
                        tangential_prior, HELD_INTRINSICS if hold_camera else FREE_INTRINSICS)
    start = _State(camera, np.asarray(T_cam_lidar, float)[:3, :3], np.asarray(T_cam_lidar, float)[:3, 3], pts_w)
    st, cov, stats = _run(prob, maps, start, ref_row, GATES_M, pri)
    cam_f, T_f = st.camera, make_pose(st.R, st.t)  # noqa: N806

    (ca, ta), (cb, tb) = _halves(prob, maps, st, pri)
    spread_t = np.abs(ta[:3, 3] - tb[:3, 3])
    spread_alone = halves_rotation_spread_deg(ca, ta[:3, :3], cb, tb[:3, :3])
    spread_r = (spread_alone if principal_point_determined
                else halves_rotation_spread_deg(ca, ta[:3, :3], cb, tb[:3, :3], False))
    spread_f = float(abs(ca.fx - cb.fx) / cam_f.fx)
    warnings = _result_warnings(stats, prob.n_points, spread_r, spread_f, cam_f, T_f, r_pri)
    diag = {**stats, "frames": frames, "formal_std": np.sqrt(np.abs(np.diag(cov))).tolist(),
            "halves_translation_m": [ta[:3, 3].tolist(), tb[:3, 3].tolist()],
            "halves_fx": [ca.fx, cb.fx], "halves_principal_point": [[ca.cx, ca.cy], [cb.cx, cb.cy]],
            "halves_rotation_alone_deg": spread_alone}
    return SurfaceBAResult(cam_f, T_f, prob.n_points, len(prob.obs_f), stats["on_surface"],
                           stats["median_reprojection_px"], stats["median_surface_m"], spread_t, spread_r, spread_f,
                           warnings, diag)


def halves_rotation_spread_deg(cam_a: Camera, r_a: np.ndarray, cam_b: Camera, r_b: np.ndarray,
                               principal_point_determined: bool = True) -> float:
    """How far two solutions' rotations disagree, degrees.

    Where the principal point is not determined (a straight drive) a pitch and a shift of cy,
    a yaw and a shift of cx, move distant points alike, and two halves of the frames may settle
    anywhere along that valley: what they must agree on is the rotation with their principal
    points' difference folded in (:func:`~camlidar.init.surface_priors.pp_frame_rotation`),
    where the distant points land. (KITTI 0009 with the straight drive's 1 deg rotation prior:
    the halves 1.24 deg apart on the rotation alone, and the adjustment was refused for the
    motion alignment, which left 28.6 cm and 2.1 deg.)
    """
    d = matrix_to_rotvec(r_a @ r_b.T)
    if not principal_point_determined:
        d = d - pp_frame_rotation(np.array([cam_a.cx - cam_b.cx, cam_a.cy - cam_b.cy]), cam_b.fx, cam_b.fy)
    return float(np.rad2deg(np.linalg.norm(d)))


def _problem(sfm, frames: list[int], lidar_poses: np.ndarray, rng: np.random.Generator,
             max_points: int) -> tuple[_Problem, np.ndarray]:
    """The adjustment's observations over ``frames``, and the SfM point index of each of its points."""
    obs_f, obs_p, obs_xy, pts_idx = _tracks(sfm, frames, rng, max_points)
    if len(pts_idx) < 50:
        raise ValueError(f"only {len(pts_idx)} SfM points are seen in two or more frames")
    remap = np.full(len(sfm.points), -1)
    remap[pts_idx] = np.arange(len(pts_idx))
    prob = _Problem(np.array(frames), np.asarray(lidar_poses)[frames], obs_f, remap[obs_p], obs_xy, len(pts_idx))
    return prob, pts_idx


def _start_points(sfm, prob: _Problem, pts_idx: np.ndarray, ref_row: np.ndarray, T_cam_lidar: np.ndarray,  # noqa: N803
                  scale: float, lateral_scale: float = 1.0) -> np.ndarray:
    """Each track point through its first frame's SfM pose, scaled, into the LiDAR world (M,3)."""
    x_inv = invert(T_cam_lidar)
    pts_w = np.zeros((len(pts_idx), 3))
    stretch = np.array([lateral_scale, lateral_scale, 1.0]) * scale
    for r in np.unique(ref_row):
        sel = np.nonzero(ref_row == r)[0]
        pose = sfm.poses[int(prob.frames[r])]  # camera-to-world (SfM)
        pc = (sfm.points[pts_idx[sel]] - pose[:3, 3]) @ pose[:3, :3] * stretch
        pl = pc @ x_inv[:3, :3].T + x_inv[:3, 3]
        w = prob.w_from_l[r]
        pts_w[sel] = pl @ w[:3, :3].T + w[:3, 3]
    return pts_w


def _halves(prob: _Problem, maps: dict[int, LocalMap], st: _State, pri: SurfacePriors
            ) -> list[tuple[Camera, np.ndarray]]:
    """(camera, T_cam_lidar) solved again on each of two independent halves of the frames, from ``st``."""
    halves = []
    for parity in (0, 1):
        keep = (prob.obs_f % 2) == parity
        views = np.bincount(prob.obs_p[keep], minlength=prob.n_points)
        pts_ok = views >= 2
        keep &= pts_ok[prob.obs_p]
        rem = np.full(prob.n_points, -1)
        rem[pts_ok] = np.arange(pts_ok.sum())
        sub = _Problem(prob.frames, prob.w_from_l, prob.obs_f[keep], rem[prob.obs_p[keep]], prob.obs_xy[keep],
                       int(pts_ok.sum()))
        sh, _, _ = _run(sub, maps, _State(st.camera, st.R, st.t, st.points[pts_ok]), _first_rows(sub),
                        GATES_M[-1:], pri)
        halves.append((sh.camera, make_pose(sh.R, sh.t)))
    return halves


def _result_warnings(stats: dict, n_points: int, spread_r: float, spread_f: float, cam_f: Camera,
                     T_f: np.ndarray, r_pri: np.ndarray) -> list[str]:  # noqa: N803
    """Why the adjustment's result should not be used, in words (empty: use it)."""
    warnings: list[str] = []
    on_surface_share = stats["on_surface"] / max(n_points, 1)
    if on_surface_share < 0.15:
        warnings.append(f"only {100 * on_surface_share:.0f} % of the SfM points lie on LiDAR surfaces")
    if stats["median_reprojection_px"] > 2.0:
        warnings.append(f"the tracks re-project with a median error of {stats['median_reprojection_px']:.1f} px")
    if spread_r > MAX_ROT_SPREAD_DEG:
        warnings.append(f"two halves of the frames disagree by {spread_r:.2f} deg on the rotation")
    if spread_f > MAX_FOCAL_SPREAD:
        warnings.append(f"two halves of the frames disagree by {100 * spread_f:.1f} % on the focal length")
    if np.linalg.norm(T_f[:3, 3]) > MAX_RIG_TRANSLATION_M:
        warnings.append(f"it put the camera {np.linalg.norm(T_f[:3, 3]):.1f} m from the LiDAR")
    moved = float(np.rad2deg(rotation_angle(r_pri.T @ T_f[:3, :3])))
    if moved > MAX_ROT_CHANGE_DEG:
        warnings.append(f"it turned the extrinsic by {moved:.1f} deg from the motion alignment")
    warnings += [f"its camera is implausible: {p}" for p in plausibility_problems(cam_f)]
    return warnings
