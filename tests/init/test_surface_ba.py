"""Structure registration and the LiDAR-surface bundle adjustment on an exact synthetic street.

A street of planes (road, two facades, a cross wall, boxes) is "scanned" densely (the local
maps) and "reconstructed" by a fake SfM in its own world and units; the tracks are the
exact projections with pixel noise. Started from intrinsics 3 % off and an extrinsic 15 cm /
0.5 deg off, the bundle adjustment must recover the camera and the extrinsic.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

import camlidar.init.surface_ba as sba
from camlidar.geometry.camera import Camera
from camlidar.geometry.pointcloud import estimate_normals, point_to_plane_icp
from camlidar.geometry.transforms import invert, make_pose, rotvec_to_matrix
from camlidar.init.sfm import SfMResult
from camlidar.init.sfm_checks import rotation_disagreement_deg
from camlidar.init.structure import FOCAL_SCAN, LocalMap, align_structure, translation_starts
from camlidar.init.surface_ba import lidar_bundle_adjust, unusual_lens_warnings
from camlidar.init.surface_priors import pp_frame_rotation, widen_rotation_prior
from camlidar.metrics import rotation_error_deg, translation_error

# Camera axes from the LiDAR's (x forward, y left, z up): x_c = -y_l, y_c = -z_l, z_c = x_l.
R_CL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_TRUE = make_pose(rotvec_to_matrix(np.array([0.004, -0.006, 0.003])) @ R_CL, np.array([0.03, -0.08, -0.27]))
CAM = Camera(720.0, 720.0, 615.0, 182.0, (-0.30, 0.10, 0.0005, -0.0004, 0.0), width=1242, height=375)


def _parked_cars(n: int):
    """The backs of n parked cars facing the car, at 8-40 m on both sides (as in _planes)."""
    ex, ey, ez = np.eye(3)
    return [(np.array([8.0 + 32.0 * i / max(n - 1, 1), (4.5 if i % 2 else -4.0), 0]), -ex, ey, ez,
             (-0.9, 0.9), (-1.7, -0.2)) for i in range(n)]


def _planes(parked: int = 0):
    """(point, normal, u-axis, v-axis, u-range, v-range) of the street's surfaces (LiDAR world);
    ``parked``: that many parked cars' backs too (:func:`_parked_cars`)."""
    ex, ey, ez = np.eye(3)
    return _parked_cars(parked) + [
        (np.array([0, 0, -1.7]), ez, ex, ey, (-10, 70), (-8, 8)),  # road
        (np.array([0, 8.0, 0]), -ey, ex, ez, (-10, 70), (-1.7, 8)),  # left facade
        (np.array([0, -7.0, 0]), ey, ex, ez, (-10, 70), (-1.7, 8)),  # right facade
        (np.array([60.0, 0, 0]), -ex, ey, ez, (-8, 8), (-1.7, 8)),  # cross wall at the end
        (np.array([20.0, 3.0, 0]), -ex, ey, ez, (-1.5, 1.5), (-1.7, 0.3)),  # a box face
        (np.array([35.0, -3.0, 0]), -ex, ey, ez, (-1.5, 1.5), (-1.7, 0.5)),
        (np.array([20.0, 1.5, 0]), -ey, ex, ez, (-1.5, 1.5), (-1.7, 0.3)),
    ]


def _sample(rng, spacing: float | None, n: int | None, parked: int = 0):
    pts, nrm = [], []
    for o, nv, u, v, ur, vr in _planes(parked):
        if spacing is not None:
            a, b = np.meshgrid(np.arange(*ur, spacing), np.arange(*vr, spacing))
            a, b = a.ravel(), b.ravel()
        else:
            area = (ur[1] - ur[0]) * (vr[1] - vr[0])
            m = max(10, int(n * area / 1600))
            a, b = rng.uniform(*ur, m), rng.uniform(*vr, m)
        pts.append(o + a[:, None] * u + b[:, None] * v)
        nrm.append(np.repeat(nv[None], len(a), axis=0))
    return np.concatenate(pts), np.concatenate(nrm)


def _street(seed: int = 0, parked: int = 0):
    rng = np.random.default_rng(seed)
    n_frames = 12
    poses = []
    for k in range(n_frames):
        yaw = 0.03 * np.sin(k / 3.0)
        poses.append(make_pose(rotvec_to_matrix(np.array([0.0, 0.0, yaw])), np.array([1.5 * k, 0.3 * np.sin(k), 0])))
    poses = np.array(poses)
    map_pts, map_n = _sample(rng, spacing=0.25, n=None, parked=parked)
    maps = {}
    for k, w in enumerate(poses):
        lw = invert(w)
        p = map_pts @ lw[:3, :3].T + lw[:3, 3]
        keep = (np.linalg.norm(p, axis=1) < 50) & (p[:, 0] > -2)
        maps[k] = LocalMap(p[keep], map_n[keep] @ lw[:3, :3].T, cKDTree(p[keep]))
    track_pts, _ = _sample(rng, spacing=None, n=3000)
    if parked:
        # Cars are textured where facades and the road are often not: SfM's points crowd on them.
        cars = [(o + rng.uniform(*ur, (150, 1)) * u + rng.uniform(*vr, (150, 1)) * v)
                for o, _, u, v, ur, vr in _parked_cars(parked)]
        track_pts = np.concatenate([track_pts, *cars])
    # Fake SfM world: a similarity of the LiDAR world (units of 1/3.2 m).
    s_true = 3.2
    sim_r = rotvec_to_matrix(np.array([0.3, -0.2, 0.5]))
    sim_t = np.array([4.0, -1.0, 2.0])

    def to_sfm(x):
        return (x @ sim_r.T + sim_t) / s_true

    observations, sfm_poses = {}, {}
    for k, w in enumerate(poses):
        cam_w = w @ invert(T_TRUE)  # camera-to-LiDAR-world
        c2w = np.eye(4)
        c2w[:3, :3] = sim_r @ cam_w[:3, :3]
        c2w[:3, 3] = to_sfm(cam_w[:3, 3])
        sfm_poses[k] = c2w
        xc = (track_pts - cam_w[:3, 3]) @ cam_w[:3, :3]
        uv, ok = CAM.project(xc, in_image=True)
        ok &= (xc[:, 2] > 1.0) & (xc[:, 2] < 45.0)
        idx = np.nonzero(ok)[0]
        observations[k] = (idx, uv[idx] + rng.normal(0, 0.3, (len(idx), 2)))
    sfm = SfMResult(CAM, sfm_poses, to_sfm(track_pts), 0.3, n_frames, observations=observations,
                    point_errors=np.full(len(track_pts), 0.3))
    return sfm, maps, poses, s_true


def _start():
    cam0 = Camera(CAM.fx * 1.03, CAM.fy * 1.03, CAM.cx + 6, CAM.cy - 4, (-0.26, 0.08, 0.0, 0.0, 0.0),
                  width=CAM.width, height=CAM.height)
    err = make_pose(rotvec_to_matrix(np.deg2rad([0.3, -0.3, 0.2])), np.array([0.10, -0.06, 0.09]))
    return cam0, err @ T_TRUE


def test_structure_registration_recovers_scale_and_rotation():
    sfm, maps, _, s_true = _street()
    _, t0 = _start()
    t1, s1, stats = align_structure(sfm, maps, t0, s_true * 1.02)
    assert not stats["failed"]
    # The SfM model here is exact, so the registration alone is accurate.
    assert abs(s1 / s_true - 1) < 0.003
    assert rotation_error_deg(T_TRUE, t1) < 0.05
    assert translation_error(T_TRUE, t1) < 0.01


def test_the_registrations_focal_scan_finds_how_much_a_wrong_focal_length_widened_the_model():
    # A model built with a focal length 22 % short, as SfM leaves it on a straight drive: the
    # depths right, the scene 1 / 0.78 as wide and high (in the cameras' common orientation).
    sfm, maps, _, s_true = _street()
    _, t0 = _start()
    c0 = sfm.poses[0]
    widen = np.array([1 / 0.78, 1 / 0.78, 1.0])

    def wide(x):  # SfM world -> camera 0 axes, widened, back
        return ((x - c0[:3, 3]) @ c0[:3, :3] * widen) @ c0[:3, :3].T + c0[:3, 3]

    poses = {k: make_pose(p[:3, :3], wide(p[:3, 3][None])[0]) for k, p in sfm.poses.items()}
    wrong = SfMResult(sfm.camera, poses, wide(sfm.points), 0.3, sfm.n_input, observations=sfm.observations,
                      point_errors=sfm.point_errors)
    _, _, plain = align_structure(wrong, maps, t0, s_true)
    t1, _, stats = align_structure(wrong, maps, t0, s_true, lateral_scales=FOCAL_SCAN)
    assert plain["lateral_scale"] == 1.0
    # Within 10 % (here 0.85: the surface adjustment after it takes the focal length the rest of
    # the way; on the cached straight drives the scan was within 4 %).
    assert abs(stats["lateral_scale"] - 0.78) < 0.1, stats["focal_scan"]
    assert stats["inlier_fraction"] > 1.5 * plain["inlier_fraction"]
    assert rotation_error_deg(T_TRUE, t1) < 1.0
    # The exact model: the scan keeps its focal length.
    _, _, exact = align_structure(sfm, maps, t0, s_true, lateral_scales=FOCAL_SCAN)
    assert exact["lateral_scale"] == 1.0, exact["focal_scan"]


def test_registration_started_along_the_free_axes_reaches_a_lever_arm_one_start_cannot():
    # A straight drive fixes neither the forward nor the sideways offset by the motion: the
    # motion's translation can be 1.5 m short of the truth along the optical axis, beyond the
    # 1 m one start may move, and on the road and the facades the points slide. Started again
    # along the free axes, the registration finds it on the parked cars' backs.
    sfm, maps, _, s_true = _street(parked=6)
    t0 = T_TRUE.copy()
    t0[:3, 3] += np.array([0.0, 0.0, 1.5])
    t_one, _, one = align_structure(sfm, maps, t0, s_true)
    assert translation_error(T_TRUE, t_one) > 0.4
    free = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    t1, _, stats = align_structure(sfm, maps, t0, s_true, free_axes=free)
    assert translation_error(T_TRUE, t1) < 0.02, stats["starts"]
    assert rotation_error_deg(T_TRUE, t1) < 0.05
    assert stats["starts"]["chosen"] is not None
    assert max(stats["starts"]["on_surface"]) > 1.2 * one["inlier_fraction"]
    # Without the cars nothing tells the starts apart by the margin: the first is kept.
    sfm, maps, _, s_true = _street()
    _, _, plain = align_structure(sfm, maps, t0, s_true, free_axes=free)
    assert plain["starts"]["chosen"] is None
    # Starts beyond the lever-arm bound are not tried.
    starts = translation_starts(np.array([0.0, 0.0, -1.5]), np.array([[0.0, 0.0, 1.0]]))
    assert [round(t[2], 3) for t in starts] == [-0.5, 0.5]


def test_a_held_camera_stays_as_given_and_the_extrinsic_is_found_for_it():
    sfm, maps, poses, s_true = _street()
    _, t0 = _start()
    res = lidar_bundle_adjust(sfm, maps, poses, CAM, t0, s_true * 1.01, hold_camera=True)
    assert not res.warnings, res.warnings
    assert res.camera == CAM
    assert len(res.diagnostics["formal_std"]) == 6  # the extrinsic alone
    assert rotation_error_deg(T_TRUE, res.T_cam_lidar) < 0.05
    assert translation_error(T_TRUE, res.T_cam_lidar) < 0.015
    # Held means held: a camera 6 px off in cx stays so, and the rotation takes it up (a yaw
    # of about 6 / fx), as it would for any fixed-intrinsics tool.
    off = Camera(CAM.fx, CAM.fy, CAM.cx + 6, CAM.cy, CAM.distortion, width=CAM.width, height=CAM.height)
    res_off = lidar_bundle_adjust(sfm, maps, poses, off, t0, s_true * 1.01, hold_camera=True)
    assert res_off.camera == off
    assert 0.2 < rotation_error_deg(T_TRUE, res_off.T_cam_lidar) < 0.8


def test_surface_bundle_adjustment_recovers_intrinsics_and_extrinsic():
    sfm, maps, poses, s_true = _street()
    cam0, t0 = _start()
    # The structure as a wrong camera would have built it is not available here, so the
    # test starts the adjustment from the exact SfM model with wrong intrinsics and extrinsic.
    res = lidar_bundle_adjust(sfm, maps, poses, cam0, t0, s_true * 1.01)
    assert not res.warnings, res.warnings
    assert abs(res.camera.fx / CAM.fx - 1) < 0.003
    assert abs(res.camera.fy / CAM.fy - 1) < 0.003
    assert abs(res.camera.cx - CAM.cx) < 2.0 and abs(res.camera.cy - CAM.cy) < 2.0
    assert abs(res.camera.distortion[0] - CAM.distortion[0]) < 0.02
    assert rotation_error_deg(T_TRUE, res.T_cam_lidar) < 0.1
    assert translation_error(T_TRUE, res.T_cam_lidar) < 0.015
    assert res.median_reprojection_px < 0.6
    assert (res.translation_spread_m < 0.03).all()


def test_point_to_plane_icp_recovers_a_known_motion():
    rng = np.random.default_rng(3)
    pts, _ = _sample(rng, spacing=0.2, n=None)
    pts = pts[np.linalg.norm(pts, axis=1) < 40]
    normals, flat = estimate_normals(pts)
    true = make_pose(rotvec_to_matrix(np.deg2rad([0.4, -0.3, 2.0])), np.array([1.2, 0.15, -0.05]))
    source = (pts[::3] - true[:3, 3]) @ true[:3, :3]  # target = true * source
    source = source + rng.normal(0, 0.01, source.shape)
    # Started as KISS-ICP would start it: 10 cm and a fraction of a degree off (along a street
    # the motion is nearly unconstrained by road and facades, so no ICP starts from nothing).
    init = make_pose(rotvec_to_matrix(np.deg2rad([0.2, 0.2, -0.3])), np.array([0.08, -0.05, 0.03])) @ true
    est, stats = point_to_plane_icp(source, pts[flat], normals[flat], init)
    assert not stats["failed"]
    assert np.linalg.norm(est[:3, 3] - true[:3, 3]) < 0.01
    assert rotation_error_deg(true, est) < 0.02


def test_rotation_agreement_flags_a_wrong_focal_length():
    yaw = np.deg2rad(np.linspace(0, 40, 10))
    lidar = {k: make_pose(rotvec_to_matrix(np.array([0, 0, a])), np.zeros(3)) for k, a in enumerate(yaw)}
    # The camera sees the same turns about its own (rotated) axis: same angles.
    same = {k: make_pose(R_CL @ p[:3, :3] @ R_CL.T, np.zeros(3)) for k, p in lidar.items()}
    # A focal length 30 % too long shrinks the recovered rotations by about as much.
    short = {k: make_pose(rotvec_to_matrix(R_CL @ np.array([0, 0, 0.7 * a])), np.zeros(3))
             for k, a in enumerate(yaw)}
    assert rotation_disagreement_deg(same, lidar) < 1e-6
    assert rotation_disagreement_deg(short, lidar) > 3.0
    straight = {k: make_pose(np.eye(3), np.array([0, 0, float(k)])) for k in range(10)}
    assert rotation_disagreement_deg(straight, straight) is None


def test_sfm_subset_keeps_only_what_the_kept_frames_see():
    sfm, _, _, _ = _street()
    sub = sfm.subset([0, 1, 2, 3])
    assert sorted(sub.poses) == [0, 1, 2, 3] and sorted(sub.observations) == [0, 1, 2, 3]
    views = np.zeros(len(sfm.points), dtype=int)
    for k in range(4):
        views[np.unique(sfm.observations[k][0])] += 1
    assert len(sub.points) == int(np.sum(views >= 2)) < len(sfm.points)
    # Every kept observation still points at the same 3-D point and pixel as before.
    old_ids = np.nonzero(views >= 2)[0]
    for k in range(4):
        idx, xy = sfm.observations[k]
        m = views[idx] >= 2
        new_idx, new_xy = sub.observations[k]
        assert np.array_equal(sub.points[new_idx], sfm.points[idx[m]])
        assert np.array_equal(new_xy, xy[m])
        assert np.array_equal(old_ids[new_idx], idx[m])
    assert len(sub.point_errors) == len(sub.points)


def _pitched_by_sfm_pp(dcy: float):
    """SfM's camera with cy ``dcy`` px off, and the extrinsic its camera frame gives (pitched to match)."""
    cam0 = Camera(CAM.fx, CAM.fy, CAM.cx, CAM.cy + dcy, CAM.distortion, width=CAM.width, height=CAM.height)
    pitched = make_pose(rotvec_to_matrix(np.array([np.arctan(dcy / CAM.fy), 0.0, 0.0])), np.zeros(3)) @ T_TRUE
    return cam0, pitched


def test_rotation_prior_coupled_to_the_principal_point_lets_the_surfaces_fix_both():
    # A cy 12 px off turns SfM's frame by +12 / fy about x (the sign the simulated drives showed:
    # SfM's cy +18.8 px, motion alignment +0.77 deg about x).
    assert np.allclose(pp_frame_rotation(np.array([0.0, 12.0]), CAM.fx, CAM.fy), [12.0 / CAM.fy, 0.0, 0.0])
    sfm, maps, poses, s_true = _street()
    cam0, pitched = _pitched_by_sfm_pp(12.0)
    tight = (pitched[:3, :3], np.deg2rad([0.05, 0.05, 0.05]), np.eye(3))
    coupled = lidar_bundle_adjust(sfm, maps, poses, cam0, pitched, s_true, rotation_prior=tight)
    alone = lidar_bundle_adjust(sfm, maps, poses, cam0, pitched, s_true, rotation_prior=tight,
                                principal_point_determined=False)
    assert abs(alone.camera.cy - CAM.cy) > 5.0  # a prior on R alone holds the pitch, and cy with it
    assert abs(coupled.camera.cy - CAM.cy) < 2.0, coupled.camera.cy - CAM.cy
    assert rotation_error_deg(T_TRUE, coupled.T_cam_lidar) < 0.1


def test_prior_widened_for_an_unmeasured_principal_point_lets_the_surfaces_fix_cy():
    sfm, maps, poses, s_true = _street()
    # SfM held the principal point at a guess 25 px above the truth: the motion alignment's
    # camera frame is pitched to match, and it claims that rotation to 0.05 deg.
    cam0, pitched = _pitched_by_sfm_pp(25.0)
    tight = (pitched[:3, :3], np.deg2rad([0.05, 0.05, 0.05]), np.eye(3))
    held = lidar_bundle_adjust(sfm, maps, poses, cam0, pitched, s_true, rotation_prior=tight,
                               principal_point_determined=False)  # the widening alone
    wide = widen_rotation_prior(tight, cam0, 0.05 * CAM.width)
    # Widened about the camera's x and y axes only (the principal point's two directions).
    cov = wide[2].T @ np.diag(wide[1] ** 2) @ wide[2]
    assert np.rad2deg(np.sqrt(cov[0, 0])) > 3.0 and np.rad2deg(np.sqrt(cov[1, 1])) > 3.0
    assert abs(np.rad2deg(np.sqrt(cov[2, 2])) - 0.1) < 1e-6  # the floor of ROT_PRIOR_FLOOR_DEG
    freed = lidar_bundle_adjust(sfm, maps, poses, cam0, pitched, s_true, rotation_prior=wide,
                                principal_point_determined=False)
    assert abs(held.camera.cy - CAM.cy) > 10.0  # the tight prior keeps the wrong pitch, and cy with it
    assert abs(freed.camera.cy - CAM.cy) < 3.0, freed.camera.cy - CAM.cy
    assert rotation_error_deg(T_TRUE, freed.T_cam_lidar) < 0.15


def test_a_tangential_distortion_no_real_lens_has_is_warned_of():
    assert unusual_lens_warnings(CAM) == []
    bent = Camera(CAM.fx, CAM.fy, CAM.cx, CAM.cy, (-0.3, 0.1, 0.0134, -0.0003, 0.0), width=CAM.width,
                  height=CAM.height)
    (text,) = unusual_lens_warnings(bent)
    assert "p1 = 0.0134" in text


def test_tracks_that_slide_over_the_scene_are_left_out(monkeypatch):
    # 12 % of the features drift outward by 0.6 px a frame (an occlusion junction, a reflection):
    # held on the surface their ray meets, the drift would go into the extrinsic.
    sfm, maps, poses, s_true = _street()
    slide = np.random.default_rng(7).random(len(sfm.points)) < 0.12
    obs = {}
    for k, (idx, xy) in sfm.observations.items():
        xy = xy.copy()
        m = slide[idx]
        xy[m, 0] += np.sign(xy[m, 0] - CAM.cx) * 0.6 * k
        obs[k] = (idx, xy)
    drifting = SfMResult(sfm.camera, sfm.poses, sfm.points, 0.3, len(poses), observations=obs,
                         point_errors=sfm.point_errors)
    cam0, t0 = _start()
    errors = {}
    for chi2 in (None, 16.0):
        monkeypatch.setattr(sba, "SLIDE_CHI2", chi2)
        res = lidar_bundle_adjust(drifting, maps, poses, cam0, t0, s_true * 1.01)
        errors[chi2] = translation_error(T_TRUE, res.T_cam_lidar)
    assert errors[16.0] < 0.005 < 0.015 < errors[None], errors
    # Exact tracks: hardly any is left out and the result is as good.
    res = lidar_bundle_adjust(sfm, maps, poses, cam0, t0, s_true * 1.01)
    assert res.diagnostics["sliding_points"] < 0.01 * res.n_points
    assert translation_error(T_TRUE, res.T_cam_lidar) < 0.005


def test_surface_priors_jacobian_matches_finite_differences_with_the_tangential_prior():
    # The tangential rows hold p1, p2 near zero (a pitched camera's keystone is otherwise taken
    # up by p1 on straight drives); every row's Jacobian must match its residual's change.
    from camlidar.init.surface_priors import FREE_INTRINSICS, SurfacePriors

    cam = Camera(CAM.fx, CAM.fy * 1.001, CAM.cx + 3, CAM.cy - 5, (-0.3, 0.1, 0.0015, -0.0009, 0.01),
                 width=CAM.width, height=CAM.height)
    r0 = rotvec_to_matrix(np.array([0.01, -0.02, 0.005])) @ R_CL
    whiten = np.diag(1.0 / np.deg2rad([0.2, 1.0, 3.0])) @ rotvec_to_matrix(np.array([0.1, 0.2, -0.3]))
    R = rotvec_to_matrix(np.array([0.003, 0.002, -0.001])) @ r0  # noqa: N806
    for couple in (False, True):
        pri = SurfacePriors(np.array([CAM.cx, CAM.cy]), r0, whiten, couple, tangential_std=0.002)
        r, j = pri.residuals(cam, R)
        assert r.shape == (8,) and np.allclose(r[6:], np.array([0.0015, -0.0009]) / 0.002)
        g = len(FREE_INTRINSICS)
        for col in range(g + 3):  # intrinsics, then the rotation (left perturbation)
            h = 1e-6 if col >= g or col >= 4 else 1e-3
            if col < g:
                p = cam.params.copy()
                p[FREE_INTRINSICS[col]] += h
                rp, _ = pri.residuals(cam.with_params(p), R)
            else:
                d = np.zeros(3)
                d[col - g] = h
                rp, _ = pri.residuals(cam, rotvec_to_matrix(d) @ R)
            # The rotation rows use the small-angle Jacobian (exact at R0; 0.2 deg away, 0.1 %),
            # and the coupled rotation leaves out its 1/fy dependence (2.6e-3 here); a tangential
            # row is 500 per unit of p.
            tol = 1e-2 * max(1.0, np.abs(j[:, col]).max())
            assert np.allclose((rp - r) / h, j[:, col], atol=tol), (couple, col)
    off = SurfacePriors(np.array([CAM.cx, CAM.cy]), r0, whiten, False)
    assert np.allclose(off.residuals(cam, R)[0][6:], 0.0)


def test_the_rotation_prior_is_widened_on_straight_drives_also_where_sfm_refined_the_principal_point():
    # Forward motion leaves SfM's principal point as free as a guess (KITTI 0009: cy 17 px
    # off, refined), so only a turning drive's refined principal point keeps the prior tight;
    # and without turns the roll about the optical axis is not held to the hand-eye's either
    # (its 0.05 deg there was 0.2-2.4 deg off on six straight drives).
    from camlidar.init.handeye import HandEyeResult
    from camlidar.init.initialize import surface_rotation_prior

    he = HandEyeResult(T_TRUE, 3.2, np.array([0.08, 0.07, 0.05]), np.eye(3), np.full(3, 0.1), np.eye(3),
                       np.zeros(3, dtype=bool), {"max_rotation_deg": 2.0})
    for refined, straight, widened in ((True, False, False), (True, True, True), (False, False, True),
                                       (False, True, True)):
        (r, std, axes), was = surface_rotation_prior(he, CAM, refined, straight)
        assert was == widened and np.allclose(r, T_TRUE[:3, :3])
        cov = axes.T @ np.diag(std**2) @ axes
        sd = np.rad2deg(np.sqrt(np.diag(cov)))
        if widened:  # about x and y by a principal point 5 % of the image width off (62 px: 4.9 deg)
            assert sd[0] > 4.0 and sd[1] > 4.0, sd
            # about z: the hand-eye's 0.05 deg at the 0.1 deg floor, or at 1 deg on a straight drive
            assert abs(sd[2] - (1.0 if straight else 0.1)) < 0.01, sd
        else:  # as the hand-eye measured it
            assert np.allclose(sd, [0.08, 0.07, 0.05]), sd


def test_halves_on_a_straight_drive_are_compared_where_distant_points_land():
    # Along the valley (cy 12 px lower, the frame pitched to match) the rotations alone differ
    # by ~0.95 deg but every distant point lands where it did; a true pitch between the halves
    # is seen either way.
    from dataclasses import replace

    d_pp = np.array([-5.0, -12.0])
    cam_b = CAM
    cam_a = replace(CAM, cx=CAM.cx + d_pp[0], cy=CAM.cy + d_pp[1])
    r_b = T_TRUE[:3, :3]
    r_a = rotvec_to_matrix(pp_frame_rotation(d_pp, CAM.fx, CAM.fy)) @ r_b
    alone = np.rad2deg(np.linalg.norm(d_pp) / CAM.fx)
    assert abs(sba.halves_rotation_spread_deg(cam_a, r_a, cam_b, r_b, True) - alone) < 0.01
    assert sba.halves_rotation_spread_deg(cam_a, r_a, cam_b, r_b, False) < 1e-6
    pitched = rotvec_to_matrix(np.array([np.deg2rad(0.5), 0.0, 0.0])) @ r_a
    assert abs(sba.halves_rotation_spread_deg(cam_a, pitched, cam_b, r_b, False) - 0.5) < 0.01
    # and a distant point projects alike through both valley ends
    x = r_b.T @ np.array([3.0, 1.0, 60.0])  # a LiDAR point 60 m ahead
    uv_a, _ = cam_a.project((r_a @ x)[None])
    uv_b, _ = cam_b.project((r_b @ x)[None])
    assert np.linalg.norm(uv_a - uv_b) < 0.3
