"""The trust assessment: the edge probe on a simulated drive, and the verdict's rules."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from camlidar import params
from camlidar.data.calibration import Calibration
from camlidar.data.drive import open_folder
from camlidar.errors import Concern
from camlidar.geometry.transforms import make_pose, rotvec_to_matrix
from camlidar.sim.drive import simulate_drive
from camlidar.trust.assess import (
    CHANCE_MIN_T,
    FAIL_LIMITS,
    RESOLUTION_PX,
    Assessment,
    assess,
    concerns_from,
    estimated_error,
    held_out_frames,
    lens_sigma_px,
    translation_to_search,
    uncertainty,
    unclaimed_translation,
    verdict,
)
from camlidar.trust.edge_probe import DIRECTIONS, ProbeResult, chance_agreement, perturbed, prepare
from fixtures.synthetic import kitti_like_calibration


@pytest.fixture(scope="module")
def sim_frames(tmp_path_factory):
    out = simulate_drive(tmp_path_factory.mktemp("trust") / "d", frames=6, seed=11, progress=False, sweep="instant")
    drive = open_folder(out)
    return ([f.load_image() for f in drive], [f.load_points() for f in drive],
            Calibration.load(Path(out) / "ground_truth.yaml"))


def _probe_result(offset_px: dict[str, float], *, gain_t: float = 10.0, shift: float = 0.0,
                  seen: dict[str, bool] | None = None, n_frames: int = 12, chance_t: float = 20.0) -> ProbeResult:
    units = {"rx": 1e-3, "ry": 1e-3, "rz": 3e-3, "tx": 0.02, "ty": 0.02, "tz": 0.05, "f": 3e-3}
    return ProbeResult(
        offset={k: offset_px.get(k, 0.0) * units[k] for k in DIRECTIONS},
        spread={k: 0.2 * units[k] for k in DIRECTIONS}, seen=seen or dict.fromkeys(DIRECTIONS, True),
        profile_t=dict.fromkeys(DIRECTIONS, 8.0), units=units, score_given=0.3, score_best=0.31, gain_t=gain_t,
        shift_px=shift, n_frames=n_frames, n_points=10000,
        chance={"score": 0.3, "chance": 0.25, "t": chance_t, "frames": n_frames})


@pytest.mark.slow
def test_probe_tells_the_ground_truth_from_a_calibration_half_a_degree_5_cm_and_3_percent_off(sim_frames):
    images, scans, gt = sim_frames
    frames = list(range(len(images)))
    at_gt = assess(images, scans, gt, frames=frames)
    assert at_gt.verdict.status == "good", at_gt.verdict.reasons
    assert at_gt.estimated_error["reprojection_px"] < 3.0
    delta = np.r_[np.deg2rad([0.3, -0.3, 0.24]), [0.03, -0.03, 0.03], 0.03]  # 0.49 deg, 5.2 cm, 3 %
    off = assess(images, scans, perturbed(gt, delta), frames=frames)
    assert off.verdict.status == "failed", off.verdict.reasons
    assert off.estimated_error["reprojection_px"] > 8.0
    # The probe's maximum is the ground truth's neighbourhood again: the focal length within 1 %.
    assert abs(off.probe.offset["f"] - 0.03) < 0.01
    assert off.probe.gain_t > 3.0


def test_clear_gain_beyond_the_limits_fails_and_a_small_one_is_good():
    bad = verdict(_probe_result({"ry": 12.0}, shift=FAIL_LIMITS[2] + 4))
    assert bad.status == "failed" and "clearly better" in bad.reasons[0]
    assert verdict(_probe_result({"ry": 0.5}, shift=1.0)).status == "good"
    # Beyond the limits but not clearly better than the given one (t below 3): not failed.
    assert verdict(_probe_result({"ry": 12.0}, shift=12.0, gain_t=1.0)).status == "uncertain"


def test_contours_that_meet_the_edges_no_better_than_by_chance_fail():
    v = verdict(_probe_result({}, chance_t=2.0))
    assert v.status == "failed" and "no better than turned" in v.reasons[0]
    assert verdict(_probe_result({}, chance_t=CHANCE_MIN_T + 1)).status == "good"
    # On a handful of frames the t says too little: the rule is left out.
    assert verdict(_probe_result({}, chance_t=2.0, n_frames=4)).status == "good"


def test_the_chance_level_tells_the_ground_truth_from_a_camera_turned_round(sim_frames):
    images, scans, gt = sim_frames
    frames = prepare(images, scans)
    at_gt = chance_agreement(frames, gt)
    assert at_gt["frames"] == len(images) and at_gt["t"] > 2 * CHANCE_MIN_T, at_gt
    # A hand-eye flipped about the camera's vertical axis (as on a simulated straight drive,
    # 174 deg off): the camera looks at what lies behind it.
    flipped = Calibration(gt.camera, make_pose(rotvec_to_matrix(np.deg2rad([0.0, 174.0, 0.0])), np.zeros(3))
                          @ gt.T_cam_lidar)
    assert chance_agreement(frames, flipped)["t"] < CHANCE_MIN_T


def test_a_direction_the_edges_do_not_see_makes_the_verdict_uncertain_never_good():
    seen = dict.fromkeys(DIRECTIONS, True) | {"tz": False}
    v = verdict(_probe_result({}, shift=0.5, seen=seen))
    assert v.status == "uncertain" and any("tz" in r for r in v.reasons)
    assert verdict(_probe_result({}, n_frames=2)).status == "uncertain"
    assert verdict(_probe_result({}), concerns=["the SfM points do not meet the LiDAR surfaces"]).status == "uncertain"


def test_a_concern_doubts_the_result_and_a_warning_that_quotes_one_does_not():
    # A first SfM failed and its retry on more frames held: the retry's result is not in doubt.
    retry = ("SfM on 12 frames failed (its motion agrees with the LiDAR's over fewer than 3 consecutive "
             "frames): it was run again on 20 frames")
    doubt = Concern("the SfM points do not meet the LiDAR surfaces (3 of 900 near one): extrinsic from the motion")
    assert concerns_from([retry, doubt]) == [doubt]
    report = {"hand_eye": {"translation_claimed": [True, True, False]}}
    assert translation_to_search(report, [retry]) == ["tz"]
    assert translation_to_search(report, [retry, doubt]) == []
    # A concern is its text in the files a run writes.
    assert yaml.safe_load(yaml.safe_dump({"warnings": [doubt]})) == {"warnings": [str(doubt)]}


def test_an_unclaimed_translation_the_edges_do_not_see_is_not_determined_not_a_tiny_sigma():
    seen = dict.fromkeys(DIRECTIONS, True) | {"tz": False}
    pr = _probe_result({"tx": 2.0}, seen=seen)
    calib = kitti_like_calibration()
    formal = dict.fromkeys(["tx", "ty", "tz", "rx", "ry", "rz", "fx", "fy", "cx", "cy"], 1e-4)
    unc, nd = uncertainty(calib, pr, formal, unclaimed_translation=["tz"])
    assert unc["tz"] is None and "tz" in nd and "turns" in nd["tz"]
    # The offset the held-out frames show is in the sigma: 2 px of 2 cm each, not the formal 0.1 mm;
    # and the probe's spread and resolution (0.2 and 1 px).
    assert math.isclose(unc["tx"], math.hypot(1e-4, 0.04, 0.004, RESOLUTION_PX * 0.02), rel_tol=1e-6)
    assert unc["cx"] > calib.camera.fx * unc["ry"] * 0.99


def test_a_rotation_or_focal_length_the_edges_do_not_see_gets_no_sigma_from_where_the_probe_stopped():
    # KITTI 0000 with no guess, its contours at chance level: the flat profiles peaked 3-10 deg
    # away, and that offset was its "1 sigma" (20 deg off).
    seen = dict.fromkeys(DIRECTIONS, True) | {"ry": False, "f": False}
    pr = _probe_result({"ry": 40.0, "f": 30.0}, seen=seen)
    calib = kitti_like_calibration()
    formal = dict.fromkeys(["tx", "ty", "tz", "rx", "ry", "rz", "fx", "fy", "cx", "cy"], 1e-4)
    unc, nd = uncertainty(calib, pr, formal)
    assert unc["ry"] is None and unc["fx"] is None and unc["fy"] is None
    assert "not measured" in nd["ry"] and "not measured" in nd["fx"]
    assert unc["cx"] is None and "ry" in nd["cx"]  # it takes the yaw's sigma, which is not known
    assert unc["rx"] is not None and unc["tz"] is not None and unc["cy"] is not None
    assert lens_sigma_px(calib, unc) is None


def test_a_probe_whose_maximum_lies_on_the_calibration_still_gives_its_resolution():
    # Simulated van rig on an s-curve (bench_real s44): the probe's maximum on the calibration
    # in tz and the focal length (offset 0, the bootstrap on the same grid point), sigma 4.4 mm
    # and 0.65 px from the spread, the errors 2.3 cm and 3.5 px.
    pr = _probe_result({})
    pr.spread = dict.fromkeys(DIRECTIONS, 1e-6)
    calib = kitti_like_calibration()
    unc, _ = uncertainty(calib, pr, dict.fromkeys(["tx", "ty", "tz", "rx", "ry", "rz", "fx", "fy", "cx", "cy"], 1e-6))
    for k in ("rx", "ry", "rz", "tx", "ty", "tz"):
        assert unc[k] >= RESOLUTION_PX * pr.units[k]
    assert unc["fx"] >= RESOLUTION_PX * pr.units["f"] * calib.camera.fx
    assert unc["cx"] >= RESOLUTION_PX * pr.units["ry"] * calib.camera.fx


def test_held_out_frames_are_those_the_refinement_did_not_use():
    used = [0, 10, 20, 30, 40]
    held = held_out_frames(45, used, n=8)
    assert len(held) == 8 and not set(held) & set(used)
    assert held_out_frames(3, [0, 1, 2]) == [0, 1, 2]  # nothing left: all frames, and the verdict says so
    report = {"structure": {"used": True, "translation_claimed": [True, False, False]}}
    assert unclaimed_translation(report) == ["ty", "tz"]
    assert unclaimed_translation({"hand_eye": {"translation_claimed": [True, True, True]}}) == []


def test_without_turns_the_principal_point_is_not_determined_and_the_rotation_carries_its_prior():
    from camlidar.trust.assess import pp_unsplit

    calib = kitti_like_calibration()
    straight = {"hand_eye": {"diversity": {"max_rotation_deg": 1.6}}}
    turns = {"hand_eye": {"diversity": {"max_rotation_deg": 27.0}}}
    assert pp_unsplit(turns, 20.0, calib.camera) is None
    px = pp_unsplit(straight, 20.0, calib.camera)
    assert px == 20.0
    pr = _probe_result({"rx": 0.5})
    unc, nd = uncertainty(calib, pr, {}, pp_unsplit_px=px)
    assert unc["cx"] is None and unc["cy"] is None and "turns" in nd["cy"]
    # KITTI drive 0009: cy 17.5 px off with the pitch 1.3 deg off the other way: within 2 sigma.
    assert 2 * unc["rx"] > np.deg2rad(1.3)
    assert verdict(pr, not_determined=nd).status == "uncertain"


def test_the_distortion_gets_no_sigma_from_the_solve_alone():
    # calibrate with no guess printed the final solve's sigma for the distortion, which the edges
    # do not check: KITTI drive 0009 p1 -0.00254 +- 0.00005 (true 0) beside cx, cy not determined;
    # a simulated turning drive with a wide lens (t58) p1 10 sigma, k3 9 sigma off.
    calib = kitti_like_calibration()
    pr = _probe_result({"rx": 0.5})
    formal = {"k1": 0.00086, "k2": 0.0023, "p1": 5e-5, "p2": 1.8e-4, "k3": 0.0019}
    unc, nd = uncertainty(calib, pr, formal, pp_unsplit_px=20.0)
    for k in ("k1", "k2", "p1", "p2", "k3"):
        assert unc[k] is None and "not measured" in nd[k] and "principal point" in nd[k]
    assert "5e-05" in nd["p1"]  # the solve's own figure stays in the reason
    assert verdict(pr, not_determined=nd).reasons == ["not determined: cx, cy"]  # the verdict as before
    unc_turns, nd_turns = uncertainty(calib, pr, formal)
    assert unc_turns["p1"] is None and "not measured" in nd_turns["p1"] and "principal point" not in nd_turns["p1"]
    assert verdict(pr, not_determined=nd_turns).status == "good"  # what the distortion's sigma never decided
    _, nd_held = uncertainty(calib, pr, {"rx": 1e-3, "tz": 0.01}, pp_unsplit_px=20.0)
    assert "held" in nd_held["k1"]  # held in the final solve (the extrinsic's alone): said so, as before
    for no_solve in (None, {}):  # camlidar check; a refinement that could not start: none held anything
        _, nd_check = uncertainty(calib, pr, no_solve)
        assert all("not measured" in nd_check[k] and "final solve" not in nd_check[k] for k in params.DISTORTION)


def test_the_estimated_error_says_it_leaves_out_the_rotation_a_free_principal_point_takes():
    # The estimate is the held-out edges' offset: a yaw with the cx shift that undoes it moves
    # no edge (re-imaged KITTI 0009: 0.04 deg estimated, 1.28 deg off). The line must say so
    # where the principal point is not determined, and only there.
    from camlidar.report.summary import verdict_line

    calib = kitti_like_calibration()
    pr = _probe_result({"rx": 0.5})
    est = estimated_error(pr)
    _, nd_straight = uncertainty(calib, pr, {}, pp_unsplit_px=20.0)
    _, nd_turns = uncertainty(calib, pr, {})

    def line(nd: dict[str, str]) -> str:
        return verdict_line(Assessment(verdict(pr, not_determined=nd), est, {}, nd, [], [], pr))

    assert "without the rotation ry, rx traded against cx, cy" in line(nd_straight)
    assert line(nd_straight).index("without the rotation") < line(nd_straight).index("):")  # inside the brackets
    assert "cx" not in nd_turns and "without the rotation" not in line(nd_turns)
    assert "without the rotation" not in line({})


@pytest.mark.slow
def test_calibrate_searches_only_the_translation_the_initialization_left_unclaimed(sim_frames, tmp_path):
    from dataclasses import replace as dc_replace

    from camlidar.geometry.transforms import make_pose
    from camlidar.pipeline import CalibrationPipeline, _HeldOut, _Initial
    from camlidar.refinement import RefineResult
    from camlidar.trust.edge_probe import prepare

    images, scans, gt = sim_frames
    t = gt.T_cam_lidar[:3, 3]
    start = Calibration(gt.camera, make_pose(gt.T_cam_lidar[:3, :3], t + np.array([0.0, 0.0, 0.15])))
    refined = RefineResult(calibration=start, std={}, covariance=np.zeros((15, 15)), iterations=[],
                           residuals_px=np.zeros(0), inliers=np.zeros(0, dtype=bool), warnings=[],
                           converged_early=False, joint=None, edge_alignment=(0.0, 0.0))
    pipe = CalibrationPipeline(tmp_path / "d", tmp_path / "out", progress=False)
    unclaimed = _Initial(start, {"hand_eye": {"translation_claimed": [True, True, False]}})
    # Searched on frames 0, 2, 4, confirmed on 1, 3, 5.
    search, rest = [0, 2, 4], [1, 3, 5]
    held_images = [images[i] for i in rest]
    held = _HeldOut(rest, prepare(held_images, [scans[i] for i in rest]))
    ims, scs = [images[i] for i in search], [scans[i] for i in search]
    out = pipe.translation_from_edges(ims, scs, unclaimed, refined, held)
    assert abs(out.calibration.T_cam_lidar[2, 3] - t[2]) < 0.08  # 15 cm off along z, searched
    assert np.allclose(out.calibration.T_cam_lidar[:2, 3], start.T_cam_lidar[:2, 3])
    report = pipe.edge_translation_report
    assert report["searched"] == ["tz"] and report["held_out"]["t"] >= 2.0
    assert "searched on the image edges" in pipe.warnings[-1]
    # Held-out frames whose scans belong to other images cannot confirm the move: it is undone.
    shuffled = [scans[i] for i in (3, 5, 1)]
    unpaired = _HeldOut(rest, prepare(held_images, shuffled))
    kept = pipe.translation_from_edges(ims, scs, unclaimed, refined, unpaired)
    assert np.allclose(kept.calibration.T_cam_lidar, start.T_cam_lidar)
    assert pipe.edge_translation_report["rejected"] and "not confirmed" in pipe.warnings[-1]
    claimed = _Initial(start, {"hand_eye": {"translation_claimed": [True, True, True]}})
    assert pipe.translation_from_edges(ims, scs, claimed, refined, held) is refined
    pipe.config = dc_replace(pipe.config, refine=dc_replace(pipe.config.refine, edge_translation=False))
    assert pipe.translation_from_edges(ims, scs, unclaimed, refined, held) is refined


def test_the_scorer_gives_what_each_frame_projected_and_sampled_alone_gives(sim_frames):
    """The probe's scores (all frames projected at once, one remap row per frame) equal, bit for
    bit, those of each frame's points projected alone and sampled as a column of pixels, with a
    frame without contour points and one whose points all leave the image."""
    import cv2

    from camlidar.geometry.transforms import transform_points
    from camlidar.trust.edge_probe import LEVELS_SIGMA_PX, ProbeFrame, _Scorer

    images, scans, gt = sim_frames
    frames = prepare(images, scans)
    empty = ProbeFrame(np.zeros((0, 3)), frames[0].edge_maps, frames[0].scan)
    frames = [empty, frames[0], empty, *frames[1:]]
    sc = _Scorer(frames, gt)
    assert sc.counts[0] == sc.counts[2] == 0 and sc.counts[1] > 100
    cam = gt.camera
    for delta in (np.zeros(7), np.r_[0.004, -0.003, 0.002, 0.05, -0.02, 0.1, 0.01], np.r_[0.0, 1.2, 0, 0, 0, 0, 0]):
        c = perturbed(Calibration(cam, np.eye(4)), delta)
        for sigma in LEVELS_SIGMA_PX:
            sums, counts = sc.frame_strengths(delta, sigma)
            want, want_n = np.zeros(len(frames)), np.zeros(len(frames))
            for i, f in enumerate(frames):
                n0 = int(sc.counts[i])
                start = int(sc.counts[:i].sum())
                uv, ok = c.camera.project(transform_points(c.T_cam_lidar, sc.points[start:start + n0]))
                ok &= cam.in_image(uv)
                if ok.any():
                    q = uv[ok].astype(np.float32)
                    want[i] = float(cv2.remap(f.edge_maps[sigma], q[:, 0:1], q[:, 1:2], cv2.INTER_LINEAR).sum())
                    want_n[i] = ok.sum()
            assert np.array_equal(sums, want) and np.array_equal(counts, want_n)
    # Turned round (172 deg) every contour is behind the camera: nothing sampled, nothing counted.
    sums, counts = sc.frame_strengths(np.r_[0.0, 3.0, 0, 0, 0, 0, 0], LEVELS_SIGMA_PX[-1])
    assert counts.sum() == 0 and sums.sum() == 0


def test_a_principal_point_the_calibration_says_is_not_determined_stays_so_in_a_check(tmp_path):
    # check of calibrate's own KITTI 0009 result said good (estimated 0.08 deg) where calibrate
    # had said uncertain, cx and cy not determined (the result 0.43 deg and 5.6 px off).
    from camlidar.trust.check import declared_not_determined

    calib = kitti_like_calibration()
    calib.extras = {"not_determined": {"cx": "no turns", "cy": "no turns", "tx": "not claimed", "k1": "held"}}
    calib.save(tmp_path / "c.yaml")
    declared = declared_not_determined(Calibration.load(tmp_path / "c.yaml"))
    assert declared == {"cx": "no turns", "cy": "no turns", "tx": "not claimed", "k1": "held"}
    pr, frames = _probe_result({"rx": 0.5}), list(range(12))
    assert assess([], [], calib, frames=frames, probe_result=pr).verdict.status == "good"
    a = assess([], [], calib, frames=frames, probe_result=pr, declared_not_determined=declared)
    assert a.verdict.status == "uncertain" and "not determined: cx, cy" in a.verdict.reasons
    assert a.uncertainty["cx"] is None and a.not_determined["cx"].startswith("no turns")
    # What the edges measure themselves is theirs to say: the translation keeps its sigma.
    assert a.uncertainty["tx"] is not None and "tx" not in a.not_determined
    assert declared_not_determined(kitti_like_calibration()) == {}


def test_the_estimated_error_leaves_unseen_directions_out_and_says_not_measured():
    # Along a direction the held-out edges do not see, the probe's offset is wherever its search
    # stopped: KITTI 0000's no-guess result (every direction unseen, 28.6 cm / 20 deg off) was
    # written "estimated error 0.0 cm, 10.50 deg, contours 114.5 px".
    from camlidar.report.summary import estimate_text, verdict_line

    none_seen = dict.fromkeys(DIRECTIONS, False)
    blind = estimated_error(_probe_result({"ry": 40.0, "tz": 5.0}, shift=114.0, seen=none_seen))
    assert blind == {"translation_m": None, "rotation_deg": None, "reprojection_px": None}
    assert estimate_text(blind) == "not measured: the held-out edges see no direction"
    pp_free = {"cx": "no turns", "cy": "no turns"}
    blind_line = verdict_line(Assessment(verdict(_probe_result({}, seen=none_seen)), blind, {}, pp_free, [], [], None))
    assert "not measured" in blind_line and "without the rotation" not in blind_line  # nothing to leave out of
    rotation_only = {**none_seen, "rx": True, "ry": True, "rz": True}
    pr = _probe_result({"ry": 2.0, "tz": 5.0}, shift=1.5, seen=rotation_only)
    est = estimated_error(pr)
    assert est["translation_m"] is None and est["rotation_deg"] == pytest.approx(np.degrees(2e-3))
    line = verdict_line(Assessment(verdict(pr), est, {}, {}, [], [], pr))
    assert "translation not measured, 0.11 deg, contours 1.5 px off" in line and "0.0 cm" not in line
    assert Assessment(verdict(pr), est, {}, {}, [], [], pr).calibration_extras()["estimated_error"] == {
        "translation_m": None, "rotation_deg": pytest.approx(np.degrees(2e-3)), "reprojection_px": 1.5}
    # An unseen direction's offset does not fail a calibration either: only what the edges see counts.
    assert verdict(_probe_result({"ry": 40.0}, shift=1.0)).status == "failed"  # 2.3 deg, seen
    assert verdict(_probe_result({"ry": 40.0}, shift=1.0, seen={**dict.fromkeys(DIRECTIONS, True), "ry": False})
                   ).status != "failed"
