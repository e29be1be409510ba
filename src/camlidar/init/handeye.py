"""Hand-eye calibration AX = XB between a monocular camera (unknown scale) and a LiDAR.

Conventions. ``X = T_cam_lidar`` maps LiDAR points into the camera. With world poses
``T_w_lidar,k`` and ``T_w_cam,k`` (X_world = T · X_sensor) of one rigid rig,
``T_w_cam,k = T_w_lidar,k · X^-1`` up to a fixed world offset, so the relative motions
``A = T_cam,i^-1 T_cam,j`` and ``B = T_lidar,i^-1 T_lidar,j`` obey ``A X = X B``:

    rotation:     R_A R_X = R_X R_B            (the rotation axes obey a = R_X b)
    translation:  R_A t_X + s t_A = R_X t_B + t_X   (t_A in SfM units, s metres per unit)

Steps: (1) a robust weighted Kabsch on matched directions (rotation axes, directions of
travel, ground normals), (2) translation and scale by linear least squares, (3) a Cauchy
refinement of all seven unknowns, (4) observability from the information matrix of the
refinement: what the data does not determine is reported in words and, for the translation,
set to zero (MDPCalib's fallback) instead of being claimed.

A ground plane seen by both sensors (``n·x + h = 0``, unit normal pointing to the sensor,
``h > 0`` the sensor's height) obeys ``n_C = R_X n_L`` and ``h_C·s = h_L - n_C·t_X``: it pins
roll/pitch and the height when driving straight leaves them open.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from camlidar.geometry.transforms import invert, make_pose, matrix_to_rotvec, rotation_angle, rotvec_to_matrix

# Assumed noise of the inputs: they weight the residual groups against each other and
# set the thresholds below which a quantity counts as determined.
SIGMA_ROT = np.deg2rad(0.2)  # relative rotation, radians
SIGMA_TRANS = 0.03  # relative translation, metres
# Plus a part proportional to the distance: odometry scale errors and drift grow with it, and
# on simulated drives they, not pixel noise, dominate the translation error of the alignment.
SIGMA_TRANS_REL = 0.02
SIGMA_NORMAL = np.deg2rad(1.0)  # ground normal, radians
SIGMA_HEIGHT = 0.05  # ground height, metres
# A quantity is claimed only when its standard deviation is below these.
MAX_ROT_STD = np.deg2rad(1.0)
MAX_TRANS_STD = 0.05
# A pair of paired frames that turned less than this everywhere: "nearly straight".
STRAIGHT_MAX_ROT_DEG = 5.0
# The start of the warning for translation components the motion leaves unobserved (zeroed):
# initialize takes it back where the LiDAR surfaces gave those components instead.
TRANSLATION_UNOBSERVED = "the translation is not observable from this motion"
TRANSLATION_RESET = "the motion alignment put the camera"  # ... m from the LiDAR: reset to zero
# Motions that disagree by more than this (median) mean one odometry is wrong.
MAX_MEDIAN_ROT_RESIDUAL_DEG = 1.0
# ... and by more than this, that the SfM model is wrong, not merely bent by a wrong focal length.
MODEL_WRONG_ROT_RESIDUAL_DEG = 3.0 * MAX_MEDIAN_ROT_RESIDUAL_DEG
# No camera sits farther than this from its LiDAR on one rig; a longer claim is a failure.
MAX_RIG_TRANSLATION_M = 3.0
# How level a vehicle camera's image rows are with the road, for the mounting fallback below.
SIGMA_MOUNT_ROLL = np.deg2rad(5.0)


@dataclass
class GroundPlane:
    """A plane ``normal·x + height = 0`` in a sensor frame; normal points towards the sensor."""

    normal: np.ndarray
    height: float
    inlier_ratio: float = 1.0

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64)
        self.normal = n / np.linalg.norm(n)
        self.height = float(self.height)


@dataclass
class HandEyeResult:
    T_cam_lidar: np.ndarray  # noqa: N815
    scale: float  # metres per SfM unit
    rotation_std_deg: np.ndarray  # per principal axis of the rotation uncertainty
    rotation_axes: np.ndarray  # (3,3) rows: principal axes in the camera frame
    translation_std_m: np.ndarray
    translation_axes: np.ndarray  # (3,3) rows: principal axes in the camera frame
    translation_claimed: np.ndarray  # (3,) bool per principal axis
    diversity: dict
    warnings: list[str] = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)

    @property
    def translation_observable(self) -> bool:
        return bool(self.translation_claimed.all())


# ---------------------------------------------------------------------------------------- motions
def motion_pairs(n: int, max_gap: int = 10) -> list[tuple[int, int]]:
    """Index pairs (i, j), i < j <= i + max_gap: long enough to turn, short enough to keep drift small."""
    return [(i, j) for i in range(n) for j in range(i + 1, min(n, i + max_gap + 1))]


def relative_motions(poses: np.ndarray, pairs: list[tuple[int, int]]) -> np.ndarray:
    """``T_i^-1 T_j`` for each pair, (M,4,4)."""
    return np.stack([invert(poses[i]) @ poses[j] for i, j in pairs]) if pairs else np.zeros((0, 4, 4))


def rotation_diversity(b_motions: np.ndarray) -> dict:
    """How much, and about how many independent axes, the rig rotated (LiDAR relative motions)."""
    rv = np.array([matrix_to_rotvec(b[:3, :3]) for b in b_motions]) if len(b_motions) else np.zeros((0, 3))
    angles = np.linalg.norm(rv, axis=1) if len(rv) else np.zeros(0)
    sv = np.linalg.svd(rv, compute_uv=False) if len(rv) >= 3 else np.zeros(3)
    trans = np.linalg.norm(b_motions[:, :3, 3], axis=1) if len(b_motions) else np.zeros(0)
    return {
        "n_motions": int(len(rv)),
        "max_rotation_deg": float(np.rad2deg(angles.max())) if len(angles) else 0.0,
        "median_rotation_deg": float(np.rad2deg(np.median(angles))) if len(angles) else 0.0,
        # Singular values of the stacked rotation vectors: the first says how much the rig
        # turned, the second how much about a second independent axis (zero for planar turns).
        "axis_singular_values_deg": [float(np.rad2deg(v)) for v in sv[:3]],
        "median_translation_m": float(np.median(trans)) if len(trans) else 0.0,
    }


def lidar_rotation_diversity(lidar_poses: np.ndarray, max_gap: int = 10) -> dict:
    """:func:`hand_eye`'s ``diversity`` from the LiDAR poses (N,4,4) alone, before any hand-eye."""
    return rotation_diversity(relative_motions(lidar_poses, motion_pairs(len(lidar_poses), max_gap)))


def consistent_frames(cam_poses: np.ndarray, lidar_poses: np.ndarray, max_gap: int = 10,
                      angle_tol_deg: float = 1.0, angle_tol_rel: float = 0.1, length_tol: float = 0.3,
                      min_length_m: float = 0.2) -> np.ndarray:
    """The longest run of consecutive frames whose camera motions agree with the LiDAR's (indices).

    A rigid rig turns both sensors by the same angle and moves them by the same distance
    (up to the visual scale, and to a lever arm that short motions keep small) whatever the
    extrinsic, so this needs no calibration. A reconstruction that breaks part-way (seen on
    the real KITTI drive 0000, slow and straight in traffic: frames 0-6 agree, then the camera
    turns 3-5 deg per step while the LiDAR turns 0.05 deg) holds a consistent run and a wrong
    rest; the hand-eye fit over all of it is ruled by the wrong rest (176 deg off).
    """
    n = len(cam_poses)
    if n != len(lidar_poses):
        raise ValueError("camera and LiDAR poses must pair up")
    ok = np.ones((n, n), dtype=bool)
    ratio = np.full((n, n), np.nan)
    for i in range(n):
        for j in range(i + 1, min(n, i + max_gap + 1)):
            a, b = invert(cam_poses[i]) @ cam_poses[j], invert(lidar_poses[i]) @ lidar_poses[j]
            ang_a, ang_b = np.rad2deg(rotation_angle(a[:3, :3])), np.rad2deg(rotation_angle(b[:3, :3]))
            ok[i, j] = abs(ang_a - ang_b) <= angle_tol_deg + angle_tol_rel * ang_b
            if np.linalg.norm(b[:3, 3]) >= min_length_m:
                ratio[i, j] = np.linalg.norm(a[:3, 3]) / np.linalg.norm(b[:3, 3])

    def run_ok(lo: int, hi: int) -> bool:  # frames lo..hi inclusive
        sub_ok = ok[lo:hi + 1, lo:hi + 1]
        r = ratio[lo:hi + 1, lo:hi + 1]
        r = r[np.isfinite(r)]
        if not sub_ok.all():
            return False
        if len(r) == 0:
            return True
        med = np.median(r)
        return bool(med > 0 and np.all(np.abs(r / med - 1.0) <= length_tol))

    best = (0, 0)
    for lo in range(n):
        hi = lo
        while hi + 1 < n and run_ok(lo, hi + 1):
            hi += 1
        if hi - lo > best[1] - best[0]:
            best = (lo, hi)
        if best[1] - best[0] + 1 >= n - lo:
            break
    return np.arange(best[0], best[1] + 1)


# ---------------------------------------------------------------------------------------- step 1
def weighted_kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotation R minimising sum w |a - R b|^2 for (N,3) vectors."""
    h = (b * w[:, None]).T @ a
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def robust_kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray, scale: float, iters: int = 10) -> np.ndarray:
    """Kabsch with iteratively re-weighted Cauchy weights: outlying pairs lose their say."""
    r = weighted_kabsch(a, b, w)
    for _ in range(iters):
        res = np.linalg.norm(a - b @ r.T, axis=1)
        r = weighted_kabsch(a, b, w / (1.0 + (res / scale) ** 2))
    return r


def initial_rotation(
    a_motions: np.ndarray,
    b_motions: np.ndarray,
    ground_cam: GroundPlane | None = None,
    ground_lidar: GroundPlane | None = None,
) -> np.ndarray:
    """R_X from matched unit directions: rotation axes, directions of travel, ground normals.

    Each pair is weighted by how well its direction is known: a rotation axis by its angle
    over the rotation noise, a travel direction by its length over the translation noise.
    The travel direction is biased by ``(R_A - I) t_X``, small for the short motions used.
    """
    a_list, b_list, w_list = [], [], []
    for a, b in zip(a_motions, b_motions):
        ra, rb = matrix_to_rotvec(a[:3, :3]), matrix_to_rotvec(b[:3, :3])
        ang = 0.5 * (np.linalg.norm(ra) + np.linalg.norm(rb))
        if ang > 1e-9:
            a_list.append(ra / np.linalg.norm(ra))
            b_list.append(rb / np.linalg.norm(rb))
            w_list.append(min((ang / SIGMA_ROT) ** 2, 1e4))
        ta, tb = a[:3, 3], b[:3, 3]
        if np.linalg.norm(ta) > 1e-12 and np.linalg.norm(tb) > 1e-9:
            a_list.append(ta / np.linalg.norm(ta))
            b_list.append(tb / np.linalg.norm(tb))
            w_list.append(min((np.linalg.norm(tb) / SIGMA_TRANS) ** 2, 1e4))
    if ground_cam is not None and ground_lidar is not None:
        a_list.append(ground_cam.normal)
        b_list.append(ground_lidar.normal)
        w_list.append(max(len(a_motions), 1) * (1.0 / SIGMA_NORMAL) ** 2 * 1e-2)
    if not a_list:
        return np.eye(3)
    a, b, w = np.array(a_list), np.array(b_list), np.array(w_list)
    return robust_kabsch(a, b, w, scale=0.1)


# ---------------------------------------------------------------------------------------- step 2
def solve_translation_scale(
    a_motions: np.ndarray,
    b_motions: np.ndarray,
    r_x: np.ndarray,
    ground_cam: GroundPlane | None = None,
    ground_lidar: GroundPlane | None = None,
    prior_sigma: float = 1.0,
) -> tuple[np.ndarray, float]:
    """(R_A - I) t_X + s t_A = R_X t_B, with the ground height and a weak zero prior on t_X."""
    rows, rhs = [], []
    for a, b in zip(a_motions, b_motions):
        sig = np.hypot(SIGMA_TRANS, SIGMA_TRANS_REL * np.linalg.norm(b[:3, 3]))
        rows.append(np.hstack([(a[:3, :3] - np.eye(3)), a[:3, 3:4]]) / sig)
        rhs.append(r_x @ b[:3, 3] / sig)
    if ground_cam is not None and ground_lidar is not None:
        n_c = r_x @ ground_lidar.normal
        rows.append(np.hstack([n_c, [ground_cam.height]])[None, :] / SIGMA_HEIGHT)
        rhs.append(np.array([ground_lidar.height]) / SIGMA_HEIGHT)
    # The prior keeps directions the data leaves open at zero instead of at noise.
    rows.append(np.hstack([np.eye(3), np.zeros((3, 1))]) / prior_sigma)
    rhs.append(np.zeros(3))
    m, y = np.vstack(rows), np.concatenate(rhs)
    sol = np.linalg.lstsq(m, y, rcond=None)[0]
    return sol[:3], float(sol[3])


# ---------------------------------------------------------------------------------------- step 3
def level_rows(r_x: np.ndarray, axis_cam: np.ndarray, up_lidar: np.ndarray) -> np.ndarray:
    """``r_x`` turned about ``axis_cam`` (camera frame) until the camera's image rows are level:
    its x axis perpendicular to ``up_lidar`` mapped into the camera, the up side towards -y."""
    a = axis_cam / np.linalg.norm(axis_cam)
    v = r_x @ (up_lidar / np.linalg.norm(up_lidar))
    v_par = (v @ a) * a
    v_perp = v - v_par
    w = np.cross(a, v_perp)
    # x of v turned by phi: v_par_x + cos(phi) v_perp_x + sin(phi) w_x = 0
    amp = np.hypot(v_perp[0], w[0])
    if amp < 1e-9:
        return r_x
    base = np.arctan2(w[0], v_perp[0])
    delta = np.arccos(np.clip(-v_par[0] / amp, -1.0, 1.0))
    best, best_up = r_x, -np.inf
    for phi in (base + delta, base - delta):
        rot = rotvec_to_matrix(a * phi)
        up = -(rot @ v)[1]
        if up > best_up:
            best, best_up = rot @ r_x, up
    return best


def _residuals(p, r0, a_motions, b_motions, ground_cam, ground_lidar, prior_sigma, up_lidar=None):
    r_x = rotvec_to_matrix(p[:3]) @ r0
    t_x, s = p[3:6], np.exp(p[6])
    ra, ta = a_motions[:, :3, :3], a_motions[:, :3, 3]
    rb, tb = b_motions[:, :3, :3], b_motions[:, :3, 3]
    # Rotation residual: small-angle log of R_A R_X (R_X R_B)^T via the skew part.
    e = ra @ r_x @ np.transpose(rb, (0, 2, 1)) @ r_x.T
    rot = 0.5 * np.stack([e[:, 2, 1] - e[:, 1, 2], e[:, 0, 2] - e[:, 2, 0], e[:, 1, 0] - e[:, 0, 1]], 1)
    tr = np.einsum("nij,j->ni", ra, t_x) + s * ta - tb @ r_x.T - t_x
    sig_t = np.hypot(SIGMA_TRANS, SIGMA_TRANS_REL * np.linalg.norm(tb, axis=1))[:, None]
    out = [(rot / SIGMA_ROT).ravel(), (tr / sig_t).ravel()]
    if ground_cam is not None and ground_lidar is not None:
        n_c = r_x @ ground_lidar.normal
        w = np.sqrt(max(len(a_motions), 1))  # the plane is measured in every frame
        out.append(w * (n_c - ground_cam.normal) / SIGMA_NORMAL)
        out.append(w * np.array([(ground_lidar.height - n_c @ t_x - s * ground_cam.height) / SIGMA_HEIGHT]))
    if up_lidar is not None:
        out.append(np.array([(r_x @ up_lidar)[0] / SIGMA_MOUNT_ROLL]))
    out.append(t_x / prior_sigma)
    return np.concatenate(out)


def refine(
    a_motions: np.ndarray,
    b_motions: np.ndarray,
    r_x: np.ndarray,
    t_x: np.ndarray,
    s: float,
    ground_cam: GroundPlane | None = None,
    ground_lidar: GroundPlane | None = None,
    prior_sigma: float = 1.0,
    up_lidar: np.ndarray | None = None,
):
    """Cauchy-robust refinement of (R_X, t_X, s); returns them, the Jacobian and the residuals.

    ``up_lidar`` (optional): the mounting prior that the camera's image rows are level with
    the road whose upward normal in the LiDAR frame it is (one residual, +-5 deg).
    """
    p0 = np.concatenate([np.zeros(3), t_x, [np.log(max(s, 1e-9))]])
    args = (r_x, a_motions, b_motions, ground_cam, ground_lidar, prior_sigma, up_lidar)
    sol = least_squares(_residuals, p0, args=args, loss="cauchy", f_scale=3.0, method="trf", x_scale="jac")
    r_new = rotvec_to_matrix(sol.x[:3]) @ r_x
    return r_new, sol.x[3:6], float(np.exp(sol.x[6])), sol.jac, sol.fun


# ---------------------------------------------------------------------------------------- driver
def _principal(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    order = np.argsort(vals)[::-1]
    return np.sqrt(np.clip(vals[order], 0, None)), vecs[:, order].T


def _describe_axis(axis: np.ndarray, names: dict[str, np.ndarray]) -> str:
    best = max(names, key=lambda k: abs(float(axis @ names[k])))
    return best


def hand_eye(
    cam_poses: np.ndarray,
    lidar_poses: np.ndarray,
    ground_cam: GroundPlane | None = None,
    ground_lidar: GroundPlane | None = None,
    max_gap: int = 10,
    prior_sigma: float = 1.0,
    level_rows_up: np.ndarray | None = None,
) -> HandEyeResult:
    """X = T_cam_lidar and the visual scale from paired world poses (N,4,4) of both sensors.

    ``ground_cam`` is the road plane in the camera frame in SfM units (its height is
    multiplied by the scale), ``ground_lidar`` the same plane in the LiDAR frame in metres.
    ``level_rows_up`` (the upward road normal in the LiDAR frame): on a nearly straight drive
    with no ground plane pair nothing in the data turns the camera about the direction of
    travel; then the usual mounting is assumed (image rows level with the road, +-5 deg) and said.
    """
    cam_poses = np.asarray(cam_poses, dtype=np.float64)
    lidar_poses = np.asarray(lidar_poses, dtype=np.float64)
    if len(cam_poses) != len(lidar_poses):
        raise ValueError("camera and LiDAR poses must pair up")
    if len(cam_poses) < 2:
        raise ValueError("hand-eye calibration needs at least two poses")
    pairs = motion_pairs(len(cam_poses), max_gap)
    a_m, b_m = relative_motions(cam_poses, pairs), relative_motions(lidar_poses, pairs)
    use_ground = ground_cam is not None and ground_lidar is not None
    gc, gl = (ground_cam, ground_lidar) if use_ground else (None, None)
    warnings: list[str] = []
    div = rotation_diversity(b_m)

    mount = None
    if not use_ground and level_rows_up is not None and div["max_rotation_deg"] < STRAIGHT_MAX_ROT_DEG:
        mount = np.asarray(level_rows_up, dtype=np.float64) / np.linalg.norm(level_rows_up)
    r0, t0, s0 = _linear_estimate(a_m, b_m, gc, gl, prior_sigma, mount, warnings)
    r_x, t_x, s, jac, fun = refine(a_m, b_m, r0, t0, s0, gc, gl, prior_sigma, up_lidar=mount)
    sigma2, (rot_std, rot_axes), (tr_std, tr_axes) = _uncertainty(jac, fun, mount)
    claimed = tr_std <= MAX_TRANS_STD

    names_c = _axis_names(lidar_poses, r_x)
    _rotation_warnings(div, use_ground, rot_std, rot_axes, names_c, warnings)
    if not claimed.all():
        weak = [f"{_describe_axis(ax, names_c)} (+-{std * 100:.0f} cm)" for std, ax in zip(tr_std, tr_axes)
                if std > MAX_TRANS_STD]
        warnings.append(
            f"{TRANSLATION_UNOBSERVED} along " + ", ".join(weak)
            + ": those components are set to zero (drive with turns, or give an initial guess)"
        )
        # Keep only what the data determines: the component along claimed principal axes.
        keep = tr_axes[claimed]
        t_x = keep.T @ (keep @ t_x) if len(keep) else np.zeros(3)

    if np.linalg.norm(t_x) > MAX_RIG_TRANSLATION_M:
        warnings.append(
            f"{TRANSLATION_RESET} {np.linalg.norm(t_x):.1f} m from the LiDAR, which no rig "
            "does: the translation is reset to zero (the visual scale or the road plane is wrong)"
        )
        t_x = np.zeros(3)
        claimed = np.zeros(3, dtype=bool)
    diag = _diagnostics(fun, a_m, b_m, r0, r_x, len(pairs), use_ground, sigma2, warnings)
    return HandEyeResult(
        T_cam_lidar=make_pose(r_x, t_x),
        scale=s,
        rotation_std_deg=np.rad2deg(rot_std),
        rotation_axes=rot_axes,
        translation_std_m=tr_std,
        translation_axes=tr_axes,
        translation_claimed=claimed,
        diversity=div,
        warnings=warnings,
        diagnostics=diag,
    )


def _linear_estimate(a_m: np.ndarray, b_m: np.ndarray, gc: GroundPlane | None, gl: GroundPlane | None,
                     prior_sigma: float, mount: np.ndarray | None, warnings: list[str]
                     ) -> tuple[np.ndarray, np.ndarray, float]:
    """Steps 1 and 2: R_X from matched directions (levelled by the mounting prior), then t_X and the scale."""
    r0 = initial_rotation(a_m, b_m, gc, gl)
    if mount is not None:
        ta = a_m[:, :3, 3]
        lengths = np.linalg.norm(ta, axis=1)
        travel_c = (ta[lengths > 0] / lengths[lengths > 0, None]).sum(axis=0)
        if np.linalg.norm(travel_c) > 1e-9:
            r0 = level_rows(r0, travel_c, mount)
        warnings.append("nothing in this drive turns the camera about the direction of travel (no turns, no "
                        "road plane seen by both sensors): that roll comes from the usual mounting, image rows "
                        "level with the road (+-5 deg)")
    t0, s0 = solve_translation_scale(a_m, b_m, r0, gc, gl, prior_sigma)
    if not s0 > 0:
        # A negative scale means the initial rotation flipped the travel direction; the
        # scale from travel lengths alone is always right in sign.
        ta = np.linalg.norm(a_m[:, :3, 3], axis=1)
        tb = np.linalg.norm(b_m[:, :3, 3], axis=1)
        s0 = float(np.sum(ta * tb) / max(np.sum(ta * ta), 1e-12))
        warnings.append("the linear hand-eye gave a non-positive visual scale; restarted from travel lengths")
    return r0, t0, s0


def _uncertainty(jac: np.ndarray, fun: np.ndarray, mount: np.ndarray | None
                 ) -> tuple[float, tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Step 4: the residual level, and the principal std and axes of the rotation and of the translation.

    Observability from the data part of the information matrix (the prior rows removed),
    scaled by the measured residual level when it exceeds the assumed noise.
    """
    n_prior = 3 + (mount is not None)  # the zero-translation prior and the mounting prior
    jd, fd = jac[:-n_prior], fun[:-n_prior]
    # A robust (median) residual level, so that the outliers the Cauchy loss rejected do not
    # inflate the uncertainty of everything else.
    sigma2 = max(float((1.4826 * np.median(np.abs(fd))) ** 2), 1.0)
    info = jd.T @ jd
    cov = np.linalg.pinv(info + 1e-12 * np.eye(7)) * sigma2
    # The rotation's uncertainty keeps the zero-translation prior (a camera sits within about a
    # metre of its LiDAR): without it, on a straight drive the tiny (R_A - I) t_X terms trade a
    # rotation error for a translation of tens of metres, and the axes that the direction of
    # travel pins read as undetermined (the real KITTI drive 0000: +-104 deg for a 3 deg one).
    jp = jac[-3:]
    cov_r = np.linalg.pinv(info / sigma2 + jp.T @ jp + 1e-12 * np.eye(7))
    return sigma2, _principal(cov_r[:3, :3]), _principal(cov[3:6, 3:6])


def _axis_names(lidar_poses: np.ndarray, r_x: np.ndarray) -> dict[str, np.ndarray]:
    """The weak directions' names in the LiDAR's terms (x forward, z up on a car), mapped into the camera."""
    names_l = {"x (LiDAR forward)": np.array([1.0, 0, 0]), "y (LiDAR left)": np.array([0, 1.0, 0]),
               "z (LiDAR up)": np.array([0, 0, 1.0])}
    travel = lidar_poses[-1, :3, 3] - lidar_poses[0, :3, 3]
    if np.linalg.norm(travel) > 1e-6:
        names_l["the driving direction"] = invert(lidar_poses[0])[:3, :3] @ travel / np.linalg.norm(travel)
    return {k: r_x @ v for k, v in names_l.items()}


def _rotation_warnings(div: dict, use_ground: bool, rot_std: np.ndarray, rot_axes: np.ndarray,
                       names_c: dict[str, np.ndarray], warnings: list[str]) -> None:
    if div["max_rotation_deg"] < STRAIGHT_MAX_ROT_DEG:
        warnings.append(
            f"the drive is nearly straight (the rig turned at most {div['max_rotation_deg']:.2f} deg between "
            "paired frames): hand-eye rotation comes from the direction of travel"
            + (" and the ground plane" if use_ground else " alone (no ground plane)")
        )
    for std, ax in zip(rot_std, rot_axes):
        if std > MAX_ROT_STD:
            warnings.append(
                f"the rotation about {_describe_axis(ax, names_c)} is weakly determined "
                f"(+-{np.rad2deg(std):.2f} deg): it needs turns about another axis"
                + ("" if use_ground else " or a ground plane seen by both sensors")
            )


def _diagnostics(fun: np.ndarray, a_m: np.ndarray, b_m: np.ndarray, r0: np.ndarray, r_x: np.ndarray,
                 n_pairs: int, use_ground: bool, sigma2: float, warnings: list[str]) -> dict:
    """The fit's residual levels (and a warning, appended, when the motions disagree)."""
    rot_res = fun[: 3 * len(a_m)].reshape(-1, 3) * SIGMA_ROT
    med_rot = float(np.rad2deg(np.median(np.linalg.norm(rot_res, axis=1))))
    if med_rot > MAX_MEDIAN_ROT_RESIDUAL_DEG:
        warnings.append(
            f"the camera and LiDAR motions do not agree (median rotation residual {med_rot:.2f} deg after "
            "alignment): the SfM reconstruction or the LiDAR odometry is wrong, do not trust this extrinsic"
        )
    sig_t = np.hypot(SIGMA_TRANS, SIGMA_TRANS_REL * np.linalg.norm(b_m[:, :3, 3], axis=1))[:, None]
    tr_res = fun[3 * len(a_m): 6 * len(a_m)].reshape(-1, 3) * sig_t
    return {
        "n_pairs": n_pairs,
        "initial_rotation_change_deg": float(np.rad2deg(np.linalg.norm(matrix_to_rotvec(r0.T @ r_x)))),
        "rotation_residual_deg_median": float(np.rad2deg(np.median(np.linalg.norm(rot_res, axis=1)))),
        "translation_residual_m_median": float(np.median(np.linalg.norm(tr_res, axis=1))),
        "used_ground_plane": bool(use_ground),
        "residual_sigma_ratio": float(np.sqrt(sigma2)),
    }
