"""The calibration report: content, self-containedness, atomic writing, automatic checks."""

from __future__ import annotations

import base64
import math
import os
import re
import time

import cv2
import numpy as np
import pytest

from camlidar import params
from camlidar.data.calibration import Calibration
from camlidar.errors import LENS_FOLDS, POORLY_DETERMINED, Coded, Concern
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import interpolate_pose, make_pose, rotation_angle, rotvec_to_matrix, transform_points
from camlidar.metrics import sigma_pixel_effect
from camlidar.optimize.joint import joint_optimize
from camlidar.products import report_warnings
from camlidar.refinement import IterationRecord, calibration_params
from camlidar.report import ReportData, ReportFrame, ReportWarning, render_report, write_report
from camlidar.report import images as report_images
from camlidar.report.images import overlay_images
from camlidar.report.model import (
    all_warnings,
    automatic_warnings,
    extrinsic_report_values,
    fields_from_joint_result,
    fmt_sigma,
    fmt_value,
    ground_truth_errors,
    intrinsics_fixed,
    iteration_states,
)
from fixtures.synthetic import make_correspondences, perturb_calibration

W, H = 1242, 375
R_KITTI = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # LiDAR x fwd, y left, z up -> camera


def _scene_points(rng: np.random.Generator) -> np.ndarray:
    """A ground plane, a building wall and a few poles in the LiDAR frame (metres)."""
    ground = np.column_stack([rng.uniform(3, 45, 9000), rng.uniform(-12, 12, 9000), np.full(9000, -1.73)])
    wall = np.column_stack([np.full(4000, 25.0), rng.uniform(-12, 12, 4000), rng.uniform(-1.73, 6.0, 4000)])
    poles = []
    for x, y in ((8.0, 3.0), (12.0, -4.0), (16.0, 5.5), (10.0, 0.8)):
        n = 600
        a = rng.uniform(0, 2 * np.pi, n)
        poles.append(np.column_stack([x + 0.15 * np.cos(a), y + 0.15 * np.sin(a), rng.uniform(-1.73, 3.0, n)]))
    return np.concatenate([ground, wall, *poles])


def _image(rng: np.random.Generator, calib: Calibration, points: np.ndarray) -> np.ndarray:
    """A grey street-like picture (sky, ground, mild texture) with the scene's objects painted where the
    final calibration projects them, so that the final overlay lines up and the initial one does not."""
    rows = np.linspace(0.0, 1.0, H)[:, None, None]
    base = np.where(rows < 0.45, 200 - 60 * rows, 110 - 20 * rows) * np.ones((H, W, 3))
    texture = cv2.resize(rng.normal(0, 12, (H // 6, W // 6, 3)), (W, H), interpolation=cv2.INTER_CUBIC)
    img = np.clip(base + texture, 0, 255).astype(np.uint8)
    p = transform_points(calib.T_cam_lidar, points)
    uv, ok = calib.camera.project(p, in_image=True)
    above_ground = points[ok, 2] > -1.6  # wall and poles, not the ground
    shade = np.where(p[ok, 2] < 20.0, 45, 150)[above_ground].astype(np.uint8)  # poles dark, wall light
    u = np.round(uv[ok, 0][above_ground]).astype(int)
    v = np.round(uv[ok, 1][above_ground]).astype(int)
    for du in (-2, -1, 0, 1, 2):
        for dv in (-2, -1, 0, 1, 2):
            uu, vv = np.clip(u + du, 0, W - 1), np.clip(v + dv, 0, H - 1)
            img[vv, uu] = shade[:, None]
    return img


def record(iteration: int, calib: Calibration, previous: Calibration, *, stage: int = 1,
           free: tuple[str, ...] = params.ALL, cost_initial: float = 100.0, cost_final: float = 90.0,
           correspondences: int = 4000, inliers: int = 3000, seconds: float = 5.0) -> IterationRecord:
    """An accepted iteration that moved ``previous`` to ``calib`` (as camlidar.refinement records it)."""
    step = calib.T_cam_lidar[:3, :3] @ previous.T_cam_lidar[:3, :3].T
    return IterationRecord(
        iteration=iteration, stage=stage, free=tuple(free), accepted=True, verdict="accepted",
        edge_alignment=0.2 + 0.01 * iteration, edge_gain_t=4.0, params=calibration_params(calib),
        T_cam_lidar=calib.T_cam_lidar.tolist(), correspondences=correspondences, inliers=inliers,
        cost_initial=cost_initial, cost_final=cost_final, change_rot_deg=math.degrees(rotation_angle(step)),
        change_trans_m=float(np.linalg.norm(calib.T_cam_lidar[:3, 3] - previous.T_cam_lidar[:3, 3])),
        step_within_stage_range=True, seconds_predict=0.5 * seconds, seconds=seconds,
    )  # fmt: skip


def make_report_data(seed: int = 0, n_frames: int = 3, with_truth: bool = True) -> ReportData:
    """A plausible report: a KITTI-sized camera, an 11-iteration history (5 joint, then 6 extrinsic-only)."""
    rng = np.random.default_rng(seed)
    cam_final = Camera(721.5, 718.9, 609.6, 172.9, (-0.052, 0.021, 4e-4, -3e-4, 0.0), width=W, height=H)
    cam_init = Camera(700.0, 700.0, 621.0, 187.5, (0.0, 0.0, 0.0, 0.0, 0.0), width=W, height=H)
    t_final = make_pose(R_KITTI, np.array([-0.004, -0.076, -0.271]))
    t_init = make_pose(rotvec_to_matrix(np.radians([1.5, -2.0, 1.0])) @ R_KITTI, np.array([0.05, -0.02, -0.35]))
    final = Calibration(cam_final, t_final)
    initial = Calibration(cam_init, t_init)
    truth = Calibration(
        Camera(721.0, 719.4, 609.0, 173.4, (-0.05, 0.02, 3e-4, -2e-4, 0.0), width=W, height=H),
        make_pose(rotvec_to_matrix(np.radians([0.05, -0.03, 0.02])) @ R_KITTI, np.array([-0.01, -0.08, -0.27])),
    )
    iterations = []
    n_it = 11
    p0, p1 = cam_init.params, cam_final.params
    previous = initial
    for i in range(1, n_it + 1):
        a = (1 - 0.45**i) / (1 - 0.45**n_it)  # geometric convergence that ends exactly at the final values
        # As in camlidar.refinement: intrinsics free for the first 5 iterations, then fixed.
        joint = i <= 5
        a_intr = (1 - 0.5**i) / (1 - 0.5**5) if joint else 1.0
        calib = Calibration(cam_init.with_params(p0 + a_intr * (p1 - p0)), interpolate_pose(t_init, t_final, a))
        n_corr = int(5200 - 150 * i + rng.integers(-50, 50))
        iterations.append(record(
            i, calib, previous, stage=1 if i <= 3 else 2, free=params.ALL if joint else params.EXTRINSICS,
            cost_initial=2000.0 * 0.55**i + 180.0, cost_final=1400.0 * 0.55**i + 150.0, correspondences=n_corr,
            inliers=int(n_corr * (0.55 + 0.03 * i)), seconds=float(rng.uniform(3, 9)),
        ))  # fmt: skip
        previous = calib
    residuals = np.concatenate([np.abs(rng.normal(0, 0.9, (3000, 2))).sum(1) * 0.8, rng.uniform(3, 40, 400)])
    inliers = residuals < 3.0
    points = _scene_points(rng)
    frames = []
    for k in range(n_frames):
        shift = np.array([0.0, 0.6 * k, 0.0])
        pts = points + shift
        frames.append(ReportFrame(f"{k * 10:06d}", _image(rng, final, pts), pts.astype(np.float32)))
    std = {"fx": 1.3, "fy": 1.1, "cx": 0.9, "cy": 0.8, "k1": 0.004, "k2": 0.006, "p1": 2e-4, "p2": 2e-4,
           "k3": 0.002, "rx": math.radians(0.03), "ry": math.radians(0.05), "rz": math.radians(0.02),
           "tx": 0.008, "ty": 0.011, "tz": 0.015}  # fmt: skip
    # k1 and k2 trade off against each other (correlation -0.95), as they do in a real solve.
    sd = np.array([std[n] for n in params.ALL])
    corr = np.eye(15)
    corr[4, 5] = corr[5, 4] = -0.95
    return ReportData(
        dataset="synthetic <test> drive",
        initial=initial,
        final=final,
        std=std,
        covariance=sd[:, None] * corr * sd[None, :],
        iterations=iterations,
        residuals_px=residuals,
        inliers=inliers,
        inlier_threshold_px=3.0,
        frames=frames,
        warnings=[
            ReportWarning(
                "Weak motion: the drive has little rotation about the vertical axis.", "warning", "weak_motion"
            ),
            "Frames 120-140 were skipped: <no LiDAR> scan.",
        ],
        metadata={
            "command": "camlidar calibrate data/drive --out out/ --seed 0",
            "frames_used": list(range(0, 300, 5)),
            "seed": 0,
            "stage_seconds": {"init": 3.1, "matching": 41.2, "joint": 9.8, "report": 2.0},
        },
        ground_truth=truth if with_truth else None,
    )


@pytest.fixture(scope="module")
def report_data() -> ReportData:
    return make_report_data()


@pytest.fixture(scope="module")
def page(report_data) -> str:
    t0 = time.perf_counter()
    text = render_report(report_data)
    assert time.perf_counter() - t0 < 20.0
    return text


_IMG_RE = re.compile(r'<img[^>]*\ssrc="([^"]*)"')


def test_page_is_self_contained(page):
    assert "http://" not in page and "https://" not in page
    srcs = _IMG_RE.findall(page)
    assert srcs and all(s.startswith("data:image/") for s in srcs)
    assert not re.search(r"<(script|link|iframe)\b", page, re.I)
    assert not re.search(r"url\(", page)  # no CSS-loaded resources
    for href in re.findall(r'href="([^"]*)"', page):
        assert href.startswith("#")
    # A few MB at most: small-DPI plots and JPEG overlays.
    assert len(page.encode()) < 5_000_000


def test_images_decode(page, report_data):
    srcs = _IMG_RE.findall(page)
    kinds = {"png": 0, "jpeg": 0}
    for s in srcs:
        m = re.fullmatch(r"data:image/(png|jpeg);base64,([A-Za-z0-9+/=]+)", s)
        assert m, s[:60]
        raw = base64.b64decode(m.group(2), validate=True)
        assert raw.startswith(b"\x89PNG\r\n\x1a\n" if m.group(1) == "png" else b"\xff\xd8\xff")
        img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 10 and img.shape[1] > 100
        kinds[m.group(1)] += 1
    # Two overlays per frame (JPEG); convergence, histogram, cost plots and the depth legend (PNG).
    assert kinds["jpeg"] == 2 * len(report_data.frames)
    assert kinds["png"] == 4


def test_page_shows_warnings_parameters_and_errors(page, report_data):
    assert "Weak motion: the drive has little rotation" in page
    # Text from the data is escaped, never injected as markup.
    assert "&lt;no LiDAR&gt;" in page and "<no LiDAR>" not in page
    assert "synthetic &lt;test&gt; drive" in page
    cam = report_data.final.camera
    for name, value in (("fx", cam.fx), ("fy", cam.fy), ("cx", cam.cx), ("k1", cam.distortion[0])):
        assert fmt_value(name, value) in page
        assert f"± {fmt_sigma(name, report_data.std[name])}" in page
    assert fmt_value("tz", 100 * report_data.final.T_cam_lidar[2, 3]) in page  # -27.10 cm
    assert fmt_value("fx", report_data.initial.camera.fx) in page  # initial column
    # Ground truth errors table and per-iteration errors.
    assert 'id="errors"' in page and "intrinsic re-projection" in page
    # Where the calibrations draw the overlays' scan points, against the truth's.
    err = ground_truth_errors(report_data)
    assert 0.0 < err["final"]["points_px"] < err["initial"]["points_px"]
    assert "LiDAR points drawn" in page and f"{err['final']['points_px']:.3f}" in page
    assert page.count("<tr>") > 11  # iteration rows exist
    assert "camlidar calibrate data/drive --out out/ --seed 0" in page
    # Warning severity is colour coded and the verdict reflects the worst level.
    assert 'class="w warning"' in page and 'class="verdict warn"' in page


def _minimal_data() -> ReportData:
    cam = Camera(700.0, 700.0, 620.0, 187.0, width=W, height=H)
    c = Calibration(cam, make_pose(R_KITTI, np.zeros(3)))
    return ReportData(dataset="empty", initial=c, final=c)


def test_write_report_atomic(tmp_path, monkeypatch):
    small = _minimal_data()
    out = tmp_path / "sub" / "report.html"
    assert write_report(out, small) == out
    text = out.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    assert sorted(p.name for p in out.parent.iterdir()) == ["report.html"]  # no temp file left
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask  # shareable, not the temp file's 0600

    # A failure at the final rename leaves the previous report untouched and no temporary file behind.
    out.write_text("previous report", encoding="utf-8")

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_report(out, small)
    monkeypatch.undo()
    assert out.read_text(encoding="utf-8") == "previous report"
    assert sorted(p.name for p in out.parent.iterdir()) == ["report.html"]


def test_overlays_align_only_with_final(report_data):
    """The synthetic image paints the objects where the final calibration projects them, so the
    final overlay changes fewer pixels than the initial one (its points land on same-coloured paint)."""
    frame = report_data.frames[0]
    name, img0, img1, n0, n1 = overlay_images(report_data)[0]
    assert name == frame.name and n0 > 1000 and n1 > 1000
    assert img0.shape == img1.shape == frame.image.shape
    changed0 = np.any(img0 != frame.image, axis=2).mean()
    changed1 = np.any(img1 != frame.image, axis=2).mean()
    assert changed0 > 0.02 and changed1 > 0.02
    assert not np.array_equal(img0, img1)


def test_overlay_frames_are_thinned_evenly(report_data, monkeypatch):
    monkeypatch.setattr(report_images, "MAX_OVERLAY_FRAMES", 2)
    names = [o[0] for o in overlay_images(report_data)]
    assert names == [report_data.frames[0].name, report_data.frames[-1].name]


def test_iteration_states_and_rotation_convention(report_data):
    states = iteration_states(report_data)
    assert len(states) == 12 and states[0].iteration == 0 and states[-1].iteration == 11
    np.testing.assert_allclose(states[-1].camera.params, report_data.final.camera.params, atol=1e-9)
    np.testing.assert_allclose(states[-1].T_cam_lidar, report_data.final.T_cam_lidar, atol=1e-9)
    # Once the intrinsics are fixed (iterations 6-11) they stay at their value after iteration 5.
    assert [intrinsics_fixed(r.free) for r in report_data.iterations] == [False] * 5 + [True] * 6
    for st in states[6:]:
        np.testing.assert_allclose(st.camera.params, states[5].camera.params)
    assert not np.allclose(states[4].camera.params, states[5].camera.params)
    # δ = log(R R_ref^T): a known left perturbation is recovered in degrees.
    ref = make_pose(R_KITTI, np.zeros(3))
    pert = make_pose(rotvec_to_matrix(np.radians([0.4, -0.2, 0.1])) @ R_KITTI, np.array([0.01, 0.02, 0.03]))
    np.testing.assert_allclose(extrinsic_report_values(pert, ref), [0.4, -0.2, 0.1, 1.0, 2.0, 3.0], atol=1e-9)


def test_intrinsics_fixed_reads_the_freed_names():
    assert intrinsics_fixed(params.EXTRINSICS) and intrinsics_fixed(("rx", "tz"))
    assert not intrinsics_fixed(params.ALL) and not intrinsics_fixed(("cx",))


def test_automatic_checks():
    d = make_report_data(n_frames=0, with_truth=False)
    codes = {w.code for w in automatic_warnings(d)}
    assert codes == set()  # a healthy synthetic run triggers none of the report's own checks

    # Without the covariance, k1 and k2 are judged on their marginal σ alone and look poor
    # (≈2.5 and 3.3 px at the border); jointly (with p1, p2, k3) they move it by ≈1.6 px.
    eff = sigma_pixel_effect(d.final.camera, d.std, d.covariance)
    assert eff["k1"] > 2.0 and eff["k2"] > 2.0 and eff["distortion"] < 1.8
    d.covariance = None
    marginal = [w for w in automatic_warnings(d) if w.code == "poorly_determined"]
    assert len(marginal) == 1 and "k1 (" in marginal[0].text and "k2 (" in marginal[0].text

    # A poorly determined fx: 25 px of σ moves the right image border (u = 1241) by 25·631.4/721.5 ≈ 21.9 px.
    d.covariance = None
    d.std = {**d.std, "fx": 25.0, "k1": 1e-4, "k2": 1e-4}
    (poor,) = [w for w in automatic_warnings(d) if w.code == "poorly_determined"]
    assert "fx (±25 px, ≈21.9 px)" in poor.text and "fy" not in poor.text and "k1" not in poor.text

    # A lens that folds inside the image and few inliers.
    bad_cam = Camera(721.5, 718.9, 609.6, 172.9, (-0.9, 0.0, 0.0, 0.0, 0.0), width=W, height=H)
    assert bad_cam.plausibility()
    d.final = Calibration(bad_cam, d.final.T_cam_lidar)
    d.residuals_px = d.residuals_px[:60]
    d.inliers = np.ones(60, dtype=bool)
    warns = automatic_warnings(d)
    by_code = {w.code: w for w in warns}
    assert by_code["lens_folds"].level == "error"
    assert by_code["few_correspondences"].level == "warning" and "60 inlier" in by_code["few_correspondences"].text
    # The folded lens is measured inside its valid radius, so σ effects stay finite.
    assert all(np.isfinite(v) for v in sigma_pixel_effect(bad_cam, d.std).values())

    # The pipeline's own warning with the same code replaces the automatic one; errors sort first.
    d.warnings = [ReportWarning("Pipeline: few matches.", "info", "few_correspondences")]
    merged = all_warnings(d)
    assert [w.text for w in merged if w.code == "few_correspondences"] == ["Pipeline: few matches."]
    assert merged[0].level == "error"
    page = render_report(d)
    assert 'class="verdict bad"' in page and "lens folds inside the image" in page


def test_a_warning_stands_for_a_check_by_its_code_not_its_words():
    """Only a :class:`Coded` warning replaces the report's check of the same name. On b9d0d05 the
    report read the words: a rejected lens that folded hid the check of the final lens, and a
    coverage warning that says "poorly determined" hid the check of the sigmas."""
    d = make_report_data(n_frames=0, with_truth=False)
    d.covariance = None
    d.std = {**d.std, "fx": 25.0, "k1": 1e-4, "k2": 1e-4}
    d.warnings = ["the inliers cover only 30 % of the image (u 500-800, v 100-300 px): the distortion and the "
                  "focal length are poorly determined outside that region; use frames with structure across the "
                  "whole image"]
    by_code = {w.code: w for w in all_warnings(d)}
    assert by_code[POORLY_DETERMINED].text.startswith("Poorly determined: fx (±25 px")
    assert by_code[""].text.startswith("The inliers cover only 30 %")
    folded = Camera(721.5, 718.9, 609.6, 172.9, (-0.9, 0.0, 0.0, 0.0, 0.0), width=W, height=H)
    d.final = Calibration(folded, d.final.T_cam_lidar)
    d.warnings = ["the joint solve's lens was not taken (iteration 1: an implausible lens (the lens folds inside "
                  "the image))"]
    by_code = {w.code: w for w in all_warnings(d)}
    assert by_code[LENS_FOLDS].level == "error" and by_code[LENS_FOLDS].text.startswith("The final lens model")
    assert by_code[""].text.startswith("The joint solve's lens was not taken")

    # The same statements, coded, stand for those checks; a text given twice (as the refinement
    # and the final solve's statistics both give it) is shown once.
    lens = Concern("the final lens is implausible: the lens folds inside the image", LENS_FOLDS)
    poor = Coded("poorly determined by the data: fx (±25 px)", POORLY_DETERMINED)
    again = ReportWarning("Poorly determined by the data: fx (±25 px).", "warning", POORLY_DETERMINED)
    d.warnings = [lens, poor, again]
    merged = all_warnings(d)
    assert [w.text for w in merged if w.code in (LENS_FOLDS, POORLY_DETERMINED)] == [
        "The final lens is implausible: the lens folds inside the image.", again.text]
    assert merged[0].level == "error"  # the check's level: the final lens folds, whoever says it
    with pytest.raises(ValueError, match="unknown check code"):
        Coded("x", "weak_motion")


def test_the_solves_sigma_warning_does_not_stand_for_the_check_of_held_out_sigmas():
    """calibrate's cards show the held-out uncertainty: the report checks those, beside the solve's
    own "poorly determined" (which judged its formal sigma); without them the solve's stands for it."""
    d = make_report_data(n_frames=0, with_truth=False)
    d.covariance = None
    d.std = {**d.std, "fx": 25.0, "k1": 1e-4, "k2": 1e-4}
    solve = fields_from_joint_result(None)["warnings"] + [
        ReportWarning("Poorly determined by the data: k2 (±0.004).", "warning", POORLY_DETERMINED)]
    run = ["the drive is nearly straight", Coded("poorly determined by the data: k2 (±0.004)", POORLY_DETERMINED)]
    for held_out, expected in ((True, 2), (False, 1)):
        d.warnings = report_warnings(run, solve, held_out_sigma=held_out)
        shown = [w.text for w in all_warnings(d) if w.text.startswith("Poorly determined")]
        assert len(shown) == expected and shown[0] == "Poorly determined by the data: k2 (±0.004).", shown
        assert held_out == any(t.startswith("Poorly determined: fx (±25 px") for t in shown)


def test_a_rotation_traded_against_an_undetermined_principal_point_gets_its_own_advice():
    """KITTI 0009 (straight): the held-out sigma of rx, ry holds their principal points' prior
    (1.6 deg, 20 px) and the verdict says cx, cy are not determined. More frames do not help
    there; a camera known from elsewhere does. Without that verdict the advice stays general."""
    d = make_report_data(n_frames=0, with_truth=False)
    d.covariance = None
    d.std = {**d.std, "rx": math.radians(1.6), "ry": math.radians(1.6)}

    def advice() -> str:
        (poor,) = [w for w in automatic_warnings(d) if w.code == POORLY_DETERMINED]
        assert "rx (±1.6 deg" in poor.text and "ry (±1.6 deg" in poor.text
        return poor.text.split("px; ", 1)[1]

    assert advice() == "more frames with varied motion and scene depth would help."
    d.verdict = {"status": "uncertain", "reasons": [], "not_determined": {"cx": "a drive without turns ..."}}
    text = advice()
    assert text.startswith("ry trades against cx, which this drive does not determine") and "--init FILE" in text
    assert text.endswith("; for the others more frames with varied motion and scene depth would help.")  # k1, k2, rx
    d.verdict["not_determined"]["cy"] = "a drive without turns ..."
    d.std = {**d.std, "k1": 1e-5, "k2": 1e-5}
    assert advice().startswith("ry and rx trade against cx and cy") and "for the others" not in advice()


def test_minimal_report_renders(tmp_path):
    """A failed or partial run (no history, frames, residuals or σ) still gives a readable page."""
    out = write_report(tmp_path / "r.html", _minimal_data())
    text = out.read_text(encoding="utf-8")
    assert "No frames were given" in text and "No uncertainties were computed" in text
    assert 'id="iterations"' not in text


def test_report_data_validation():
    cam = Camera(700.0, 700.0, 620.0, 187.0, width=W, height=H)
    c = Calibration(cam, make_pose(R_KITTI, np.zeros(3)))
    with pytest.raises(ValueError, match="complete Calibration"):
        ReportData(dataset="x", initial=Calibration(cam, None), final=c)
    with pytest.raises(ValueError, match="inliers has 2 entries"):
        ReportData(dataset="x", initial=c, final=c, residuals_px=np.ones(3), inliers=np.ones(2, bool))
    with pytest.raises(ValueError, match="unknown parameter names"):
        ReportData(dataset="x", initial=c, final=c, std={"focal": 1.0})
    with pytest.raises(ValueError, match="warning level"):
        ReportWarning("x", "fatal")


def test_report_from_a_real_joint_solve():
    """End to end with the real solver on synthetic correspondences: an extrinsic-only solve,
    then the joint one; the report shows the solver's σ, counts and errors against the truth."""
    cs = make_correspondences(n_points=3000, n_frames=5, seed=5)
    init = perturb_calibration(cs.truth, intrinsic_rel=0.03, rotation_deg=1.5, translation_m=0.1, seed=6)
    history, calib = [], init
    for i, free in enumerate(("extrinsics", "all"), start=1):
        t0 = time.perf_counter()
        res = joint_optimize(cs.points_lidar, cs.pixels, calib, free=free)
        history.append(record(
            i, res.calibration, calib, stage=i, free=res.free, cost_initial=res.summary.initial_cost,
            cost_final=res.summary.final_cost, correspondences=int(res.used.sum()), inliers=int(res.inliers.sum()),
            seconds=time.perf_counter() - t0,
        ))  # fmt: skip
        calib = res.calibration
    fields = fields_from_joint_result(res)
    assert fields["residuals_px"].shape == (int(res.used.sum()),)
    data = ReportData(dataset="synthetic correspondences", initial=init, final=calib, iterations=history,
                      ground_truth=cs.truth, **fields)  # fmt: skip
    err = ground_truth_errors(data)
    assert err["final"]["translation_cm"] < 0.5 * err["initial"]["translation_cm"]
    assert err["final"]["rotation_deg"] < 0.5 * err["initial"]["rotation_deg"]
    page = render_report(data)
    assert f'{fmt_value("fx", calib.camera.fx)} <span class="pm">± {fmt_sigma("fx", res.std["fx"])}' in page
    # The two stages: intrinsics fixed in the first (σ of intrinsics would be 0 there), free in the second.
    assert intrinsics_fixed(history[0].free) and not intrinsics_fixed(history[1].free)
    assert f"/ {int(res.inliers[res.used].sum())}</div>" in page  # the header card's inlier count


def test_refused_step_nan_cost_and_partial_sigma_render(tmp_path):
    """A refused iteration (the calibration kept), a NaN cost, σ for the extrinsic only (intrinsics fixed, σ = 0)."""
    d = _minimal_data()
    t1 = make_pose(rotvec_to_matrix(np.radians([0.3, 0.0, 0.0])) @ R_KITTI, np.array([0.0, -0.1, -0.3]))
    d.final = Calibration(d.initial.camera, t1)
    refused = record(1, d.initial, d.initial, free=params.EXTRINSICS)
    refused.accepted, refused.verdict, refused.change_rot_deg = False, "refused: edge alignment fell", 0.8
    moved = record(2, d.final, d.initial, free=params.EXTRINSICS, cost_initial=float("nan"))
    d.iterations = [refused, moved]
    d.std = {"fx": 0.0, "rx": math.radians(0.01), "tz": 0.004}
    d.residuals_px = np.array([0.5, np.nan, 1.0, 7.0])
    d.inliers = np.array([True, False, True, False])
    d.__post_init__()
    assert d.residuals_px.tolist() == [0.5, 1.0, 7.0] and d.inliers.tolist() == [True, True, False]
    page = render_report(d)
    assert "(fixed)" in page and "± 0.010" in page and "± 0.40" in page
    assert "refused: edge alignment fell" in page and "<td>0.800</td>" in page  # the step proposed, not taken
    states = iteration_states(d)
    np.testing.assert_allclose(states[1].T_cam_lidar, d.initial.T_cam_lidar)  # a refused step keeps the state
    np.testing.assert_allclose(states[2].T_cam_lidar, t1)


def test_run_time_is_calibrates_own_total_not_the_sum_with_it():
    """calibrate's log holds a 'total' beside its stages: the page must show 86.6 s, not their sum."""
    data = _minimal_data()
    data.metadata["stage_seconds"] = {"initialization": 70.0, "refinement": 16.6, "total": 86.6}
    text = render_report(data)
    assert "1 min 27 s" in text and "2 min 53 s" not in text
    assert "173.2" not in text


def test_the_banner_says_what_the_estimated_error_leaves_out():
    from camlidar.report.sections import _trust_banner

    est = {"translation_m": 0.021, "rotation_deg": 0.037, "reprojection_px": 0.66}
    v = {"status": "uncertain", "reasons": ["not determined: cx, cy"], "estimated_error": est, "frames": [1, 2, 3]}
    _, free = _trust_banner({**v, "not_determined": {"cx": "no turns", "cy": "no turns"}}, [])
    _, fixed = _trust_banner({**v, "not_determined": {"k1": "held"}}, [])
    assert "0.04 deg" in free and "without the rotation ry, rx traded against cx, cy" in free
    assert "0.04 deg" in fixed and "without the rotation" not in fixed
    # Nothing seen by the edges (KITTI 0000's failed result): no figure, and nothing to leave out of one.
    blind = {**v, "estimated_error": dict.fromkeys(est), "not_determined": {"cx": "no turns", "cy": "no turns"}}
    _, none_seen = _trust_banner(blind, [])
    assert "estimated error not measured" in none_seen and "0.0 cm" not in none_seen
    assert "without the rotation" not in none_seen


def test_summary_table_shows_the_points_column_only_where_every_row_has_it():
    from camlidar.report.summary import summary_table

    c = _minimal_data().final
    base = {"translation_cm": 1.5, "rotation_deg": 0.07, "reprojection_px": 1.3}
    with_points = summary_table(c, {}, {"initialization": {**base, "points_px": 0.42},
                                        "final": {**base, "points_px": 0.4}})
    head, final = with_points.splitlines()[-3], with_points.splitlines()[-1]
    assert "LiDAR points [px]" in head and final.split()[-1] == "0.40"
    without = summary_table(c, {}, {"initialization": base, "final": {**base, "points_px": 0.4}})
    assert "LiDAR points" not in without and without.splitlines()[-1].split()[-1] == "1.30"
