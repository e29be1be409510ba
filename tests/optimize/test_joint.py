"""Joint robust intrinsic+extrinsic optimisation (issue #4) on synthetic correspondences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camlidar import CamlidarError, joint_optimize
from camlidar.data.calibration import Calibration
from camlidar.errors import FEW_CORRESPONDENCES, POORLY_DETERMINED
from camlidar.geometry.lens import COUPLING_WEAK_PX_PER_DEG, coupling_warning, rotation_pp_coupling
from camlidar.geometry.transforms import invert, make_pose, rotvec_to_matrix, transform_points
from camlidar.metrics import calibration_errors
from camlidar.optimize.residuals import Problem, State
from camlidar.params import ALL
from fixtures.synthetic import (
    cramer_rao_bound,
    kitti_like_calibration,
    make_correspondences,
    metric_bounds,
    param_error,
    perturb_calibration,
)

PP_AUTO = 0.10 * 1392  # the default prior's σ for the KITTI-like camera


@pytest.fixture(scope="module")
def problem():
    cs = make_correspondences(n_points=5000, seed=21)
    init = perturb_calibration(cs.truth, seed=22)
    return cs, init


@pytest.fixture(scope="module")
def solved(problem):
    cs, init = problem
    return joint_optimize(cs.points_lidar, cs.pixels, init)


def test_analytic_jacobian_matches_finite_differences():
    cs = make_correspondences(n_points=50, outlier_fraction=0.0, seed=3)
    calib = perturb_calibration(cs.truth, seed=4, intrinsic_rel=0.03, rotation_deg=2.0, translation_m=0.1)
    prob = Problem(cs.points_lidar, cs.pixels, np.ones(50), 1392, 512)
    st = State(calib.camera.params, calib.T_cam_lidar[:3, :3], calib.T_cam_lidar[:3, 3])
    idx = np.arange(50)
    r0, valid, jac = prob.linearize(st, idx, np.arange(15))
    assert valid.all()
    steps = np.array([1e-3] * 4 + [1e-6] * 5 + [1e-7] * 3 + [1e-6] * 3)
    for k in range(15):
        e = np.zeros(15)
        e[k] = steps[k]
        rp, _ = prob.residuals(st.step(e, np.arange(15)), idx)
        rm, _ = prob.residuals(st.step(-e, np.arange(15)), idx)
        num = (rp - rm) / (2 * steps[k])
        scale = np.abs(jac[:, :, k]).max() + 1e-12
        assert np.abs(num - jac[:, :, k]).max() < 1e-5 * scale, ALL[k]
    _, _, jt = prob.linearize_t(st, np.arange(15))
    assert np.allclose(np.moveaxis(jt, 0, -1), jac)


def test_recovers_within_twice_the_cramer_rao_bound(problem, solved):
    cs, init = problem
    res = solved
    assert res.summary.termination.startswith("converged")
    assert res.summary.final_cost < res.summary.initial_cost
    crb = cramer_rao_bound(cs, pp_prior_sigma_px=PP_AUTO)
    err = param_error(cs.truth, res.calibration)
    # Joint test of all 15 errors: Mahalanobis² under the CRB, χ²(15) 99.9 % = 37.7;
    # an efficient solve sits near 15, a 2x-too-large error vector near 60.
    maha = float(err @ np.linalg.solve(crb, err))
    assert maha < 37.7, maha
    met = calibration_errors(cs.truth, res.calibration)
    bound = metric_bounds(cs.truth, crb, n_draws=60, seed=1)
    for key in ("translation_cm", "rotation_deg", "reprojection_px"):
        assert met[key] <= 2.0 * bound[key], (key, met[key], bound[key])
    # Inliers found: nearly all true inliers kept, nearly all gross outliers rejected.
    true_in = ~cs.is_outlier
    assert res.inliers[true_in].mean() > 0.97
    assert res.inliers[cs.is_outlier].mean() < 0.02
    assert abs(res.summary.sigma_px - 1.0) < 0.05
    assert res.residuals.shape == (5000, 2) and res.covariance.shape == (15, 15)


def test_prior_off_ablation_converges_and_prior_acts(problem):
    cs, init = problem
    res = joint_optimize(cs.points_lidar, cs.pixels, init, pp_prior_sigma_px=None)
    assert res.summary.termination.startswith("converged")
    crb = cramer_rao_bound(cs, pp_prior_sigma_px=None)
    err = param_error(cs.truth, res.calibration)
    assert float(err @ np.linalg.solve(crb, err)) < 37.7
    # A very tight prior holds the principal point at its (wrong) start: the prior is live.
    tight = joint_optimize(cs.points_lidar, cs.pixels, init, pp_prior_sigma_px=0.01)
    assert np.abs(tight.calibration.camera.params[2:4] - init.camera.params[2:4]).max() < 0.1
    assert tight.std["cx"] < 0.011 and res.std["cx"] > 0.1


def test_rotation_stays_on_so3(solved):
    r = solved.calibration.T_cam_lidar[:3, :3]
    assert np.abs(r @ r.T - np.eye(3)).max() < 1e-12
    assert abs(np.linalg.det(r) - 1.0) < 1e-12


def test_points_behind_camera_and_beyond_rmax_are_left_out(problem, solved):
    cs, init = problem
    rng = np.random.default_rng(5)
    t_lc = invert(cs.truth.T_cam_lidar)
    behind = np.column_stack([rng.uniform(-5, 5, 300), rng.uniform(-2, 2, 300), rng.uniform(-30, -3, 300)])
    # r = 2.5 > r_max = 1.265 of the KITTI cam 03 lens: would fold back into the image.
    ang = rng.uniform(0, 2 * math.pi, 300)
    wide = np.column_stack([2.5 * np.cos(ang), 2.5 * np.sin(ang), np.ones(300)]) * rng.uniform(3, 20, 300)[:, None]
    extra_cam = np.vstack([behind, wide])
    # Their "observed" pixels are where the folded projection lands, i.e. consistent with
    # the wrong (folded) model: if they were used, they would bias the solution.
    uv_fold = cs.truth.camera.distort(extra_cam[:, :2] / np.abs(extra_cam[:, 2:3]))
    uv_fold = np.column_stack([cs.truth.camera.fx * uv_fold[:, 0] + 600, cs.truth.camera.fy * uv_fold[:, 1] + 250])
    pts = np.vstack([cs.points_lidar, transform_points(t_lc, extra_cam)])
    pix = np.vstack([cs.pixels, uv_fold])
    res = joint_optimize(pts, pix, init)
    assert not res.used[5000:].any()
    assert np.isnan(res.residuals[5000:]).all()
    assert res.used[:5000].all()
    d = param_error(solved.calibration, res.calibration)
    assert np.all(np.abs(d) <= 0.05 * np.array([solved.std[n] for n in ALL]) + 1e-12)


def test_observability_warnings():
    truth = kitti_like_calibration()
    good = make_correspondences(n_points=3000, seed=8)
    res = joint_optimize(good.points_lidar, good.pixels, truth)
    words = " ".join(res.observability["warnings"])
    assert res.observability["warnings"] == [], words
    # cx/ry are near-interchangeable for this lens yet resolved by 3000 points: a note only.
    assert any("cx and ry" in n for n in res.observability["notes"])
    assert res.observability["condition"] > 1 and len(res.observability["eigenvalues"]) == 15

    one_depth = make_correspondences(n_points=3000, depth_range=(10.0, 10.5), seed=9)
    res = joint_optimize(one_depth.points_lidar, one_depth.pixels, truth)
    assert any("one depth" in w for w in res.observability["warnings"])
    assert any(w.startswith("poorly determined") for w in res.observability["warnings"])

    narrow = make_correspondences(n_points=3000, region=(600, 180, 760, 280), seed=10)
    res = joint_optimize(narrow.points_lidar, narrow.pixels, truth)
    assert any("cover only" in w for w in res.observability["warnings"])
    assert any(w.startswith("poorly determined") and "k2" in w for w in res.observability["warnings"])
    assert any("cx and ry" in w for w in res.observability["warnings"])  # cx is poor there: a warning
    # The report knows the one that says what its own check of the sigmas says by its code, not its
    # words: the coverage warning also says "poorly determined" and carries none.
    codes = {w: getattr(w, "code", "") for w in res.observability["warnings"]}
    assert {c for w, c in codes.items() if w.startswith("poorly determined")} == {POORLY_DETERMINED}
    assert all(c == "" for w, c in codes.items() if not w.startswith("poorly determined")), codes

    few = make_correspondences(n_points=120, outlier_fraction=0.0, seed=11)
    res = joint_optimize(few.points_lidar, few.pixels, truth)
    assert [w.code for w in res.observability["warnings"] if "too few" in w] == [FEW_CORRESPONDENCES]
    # Plenty of points for the extrinsic alone: no count warning then.
    many = make_correspondences(n_points=400, outlier_fraction=0.0, seed=11)
    res = joint_optimize(many.points_lidar, many.pixels, truth, free="extrinsics")
    assert not any("too few" in w for w in res.observability["warnings"])


def test_covariance_matches_monte_carlo_spread():
    truth = kitti_like_calibration()
    base = make_correspondences(n_points=3000, seed=12)
    cam = truth.camera
    uv_true, _ = cam.project(transform_points(truth.T_cam_lidar, base.points_lidar))
    rng = np.random.default_rng(13)
    errs, preds = [], []
    for k in range(20):
        pix = uv_true + rng.normal(0.0, 1.0, uv_true.shape)
        out = rng.random(len(pix)) < 0.3
        pix[out] = np.column_stack([rng.uniform(0, cam.width, out.sum()), rng.uniform(0, cam.height, out.sum())])
        init = perturb_calibration(truth, seed=100 + k)
        res = joint_optimize(base.points_lidar, pix, init)
        errs.append(param_error(truth, res.calibration))
        preds.append([res.std[n] for n in ALL])
    spread = np.std(errs, axis=0, ddof=1)
    pred = np.sqrt(np.mean(np.square(preds), axis=0))
    ratio = pred / spread
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), dict(zip(ALL, ratio.round(2), strict=True))


def test_weights_down_weight_bad_matches(problem, solved):
    cs, init = problem
    # 1500 extra matches with a systematic 4 px shift: inside the Cauchy scale's reach,
    # so at full weight they pull the solution; at weight 1e-6 they must not.
    rng = np.random.default_rng(14)
    cam = cs.truth.camera
    pts_cam = cam.unproject(np.column_stack([rng.uniform(0, 1391, 1500), rng.uniform(0, 511, 1500)]))
    pts_cam *= rng.uniform(2, 60, 1500)[:, None]
    uv, ok = cam.project(pts_cam)
    keep = ok
    biased = uv[keep] + np.array([4.0, 0.0])
    pts = np.vstack([cs.points_lidar, transform_points(invert(cs.truth.T_cam_lidar), pts_cam[keep])])
    pix = np.vstack([cs.pixels, biased])
    w = np.concatenate([np.ones(5000), np.full(keep.sum(), 1e-6)])
    down = joint_optimize(pts, pix, init, weights=w)
    full = joint_optimize(pts, pix, init)
    sd = np.array([solved.std[n] for n in ALL])
    d_down = np.abs(param_error(solved.calibration, down.calibration)) / sd
    d_full = np.abs(param_error(solved.calibration, full.calibration)) / sd
    assert d_down.max() < 0.1
    assert d_full.max() > 3.0


def test_free_extrinsics_keeps_intrinsics_fixed(problem):
    cs, _ = problem
    init = perturb_calibration(cs.truth, seed=30, intrinsic_rel=0.0)
    res = joint_optimize(cs.points_lidar, cs.pixels, init, free="extrinsics")
    assert np.array_equal(res.calibration.camera.params, init.camera.params)
    assert np.all(res.covariance[:9] == 0) and np.all(res.covariance[:, :9] == 0)
    e = calibration_errors(cs.truth, res.calibration)
    assert e["translation_cm"] < 0.2 and e["rotation_deg"] < 0.02
    res = joint_optimize(cs.points_lidar, cs.pixels, init, free=["rotation", "fx", "fy"])
    assert res.free == ("fx", "fy", "rx", "ry", "rz")
    assert np.allclose(res.calibration.T_cam_lidar[:3, 3], init.T_cam_lidar[:3, 3])


def test_bad_input_raises_clear_errors(problem):
    cs, init = problem
    with pytest.raises(CamlidarError, match="shape"):
        joint_optimize(cs.points_lidar[:, :2], cs.pixels, init)
    with pytest.raises(CamlidarError, match="match the points"):
        joint_optimize(cs.points_lidar, cs.pixels[:10], init)
    with pytest.raises(CamlidarError, match="unknown free parameter 'focus'"):
        joint_optimize(cs.points_lidar, cs.pixels, init, free=["focus"])
    with pytest.raises(CamlidarError, match="unknown loss"):
        joint_optimize(cs.points_lidar, cs.pixels, init, loss="tukey")
    with pytest.raises(CamlidarError, match="needs both"):
        joint_optimize(cs.points_lidar, cs.pixels, Calibration(init.camera, None))
    with pytest.raises(CamlidarError, match="weights"):
        joint_optimize(cs.points_lidar, cs.pixels, init, weights=np.ones(3))


def test_rotation_update_is_a_left_perturbation():
    # The covariance's rx, ry, rz are about the camera axes: exp(δ) R.
    calib = kitti_like_calibration()
    st = State(calib.camera.params, calib.T_cam_lidar[:3, :3], calib.T_cam_lidar[:3, 3])
    delta = np.zeros(15)
    delta[9:12] = [0.01, -0.02, 0.005]
    new = st.step(delta, np.arange(15))
    assert np.allclose(new.r, rotvec_to_matrix(delta[9:12]) @ st.r)
    assert np.allclose(make_pose(new.r, new.t)[:3, 3], st.t)


def test_cli_joint_solve(tmp_path, capsys):
    from camlidar.cli import main  # deferred: typer and the CLI's imports (~0.3 s)

    cs = make_correspondences(n_points=2000, seed=40)
    init = perturb_calibration(cs.truth, seed=41)
    corr = tmp_path / "corr.npz"
    np.savez(corr, points=cs.points_lidar, pixels=cs.pixels)
    init_path = tmp_path / "init.yaml"
    init.save(init_path)
    out = tmp_path / "out.yaml"
    assert main(["joint-solve", str(corr), str(init_path), "--out", str(out)]) == 0
    est = Calibration.load(out)
    e = calibration_errors(cs.truth, est)
    assert e["translation_cm"] < 1.0 and e["rotation_deg"] < 0.1 and e["reprojection_px"] < 1.5
    assert est.extras["joint_solve"]["inliers"] > 1300
    # No silent overwrite; a clear one-line error for a broken correspondence file.
    assert main(["joint-solve", str(corr), str(init_path), "--out", str(out)]) == 2
    assert "exists already" in capsys.readouterr().err
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3 4\n")
    assert main(["joint-solve", str(bad), str(init_path), "--out", str(tmp_path / "o2.yaml")]) == 2
    assert "line 1: expected 5 or 6 columns" in capsys.readouterr().err
    # Text format with weights, extrinsics only.
    txt = tmp_path / "corr.txt"
    np.savetxt(txt, np.column_stack([cs.points_lidar, cs.pixels, np.ones(2000)]))
    assert (
        main(
            [
                "joint-solve",
                str(txt),
                str(init_path),
                "--out",
                str(tmp_path / "o3.yaml"),
                "--free",
                "extrinsics",
                "--no-pp-prior",
            ]
        )
        == 0
    )
    assert np.allclose(Calibration.load(tmp_path / "o3.yaml").camera.params, init.camera.params)


def test_noise_free_matches_are_inliers_with_finite_covariance():
    cs = make_correspondences(n_points=800, noise_px=0.0, outlier_fraction=0.0, seed=50)
    init = perturb_calibration(cs.truth, seed=51, intrinsic_rel=0.02, rotation_deg=1.0, translation_m=0.05)
    res = joint_optimize(cs.points_lidar, cs.pixels, init)
    assert res.inliers.mean() > 0.99
    assert np.all(np.isfinite(res.covariance))
    e = calibration_errors(cs.truth, res.calibration)
    assert e["translation_cm"] < 1e-3 and e["rotation_deg"] < 1e-4 and e["reprojection_px"] < 1e-3


def test_prior_center_can_be_anchored_elsewhere(problem):
    cs, init = problem
    anchor = cs.truth.camera.params[2:4] + np.array([30.0, -20.0])
    res = joint_optimize(cs.points_lidar, cs.pixels, init, pp_prior_sigma_px=0.01, pp_prior_center=anchor)
    assert np.abs(res.calibration.camera.params[2:4] - anchor).max() < 0.1
    with pytest.raises(CamlidarError, match="pp_prior_center"):
        joint_optimize(cs.points_lidar, cs.pixels, init, pp_prior_center=[1.0, 2.0, 3.0])


def test_rotation_pp_coupling_depends_on_the_lens():
    from camlidar.sim.drive import CAMERA_PRESETS  # deferred: the simulator's imports (trimesh, ~1-3 s)

    kitti = rotation_pp_coupling(CAMERA_PRESETS["kitti"])
    # A 1° yaw is absorbed by a cx shift of about fx·π/180 px (opposite sign: the image moves the other way).
    assert kitti["yaw"]["pp_shift_px_per_deg"] == pytest.approx(-CAMERA_PRESETS["kitti"].fx * math.pi / 180, rel=0.03)
    assert kitti["pitch"]["pp_shift_px_per_deg"] == pytest.approx(CAMERA_PRESETS["kitti"].fy * math.pi / 180, rel=0.03)
    # KITTI's short, strongly distorted image leaves ~0.3 px/° of yaw; the tall wide lens 2 px/°.
    assert kitti["yaw"]["residual_rms_px_per_deg"] < COUPLING_WEAK_PX_PER_DEG
    assert "cx" in coupling_warning(kitti) and "yaw" in coupling_warning(kitti)
    assert "--init" in coupling_warning(kitti)  # what takes the trade out: a camera known from elsewhere
    wide = rotation_pp_coupling(CAMERA_PRESETS["wide"])
    assert min(c["residual_rms_px_per_deg"] for c in wide.values()) > 3 * COUPLING_WEAK_PX_PER_DEG
    assert coupling_warning(wide) is None
    # A lens that folds over nearly the whole image has nothing to measure, and no warning.
    folded = CAMERA_PRESETS["wide"].with_params(np.r_[CAMERA_PRESETS["wide"].params[:4], -50.0, 0, 0, 0, 0])
    assert rotation_pp_coupling(folded) == {} and coupling_warning({}) is None
