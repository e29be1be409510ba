"""Edge alignment peaks at the true calibration, on real and simulated frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from camlidar.alignment import (
    AlignmentFrame,
    contours_seen,
    edge_alignment,
    edge_scores,
    lidar_edge_points,
    paired_gain_t,
    pooled_score,
    prepare_frames,
    seen_by_camera,
)
from camlidar.data.calibration import Calibration
from camlidar.data.drive import open_folder
from camlidar.data.kitti import load_ground_truth, open_kitti_raw
from camlidar.geometry.transforms import make_pose, pose_from_rotvec
from camlidar.sim.drive import simulate_drive
from fixtures.synthetic import kitti_like_calibration


def _perturbed(gt: Calibration, rot_deg=(0, 0, 0), trans_m=(0, 0, 0)) -> Calibration:
    d = pose_from_rotvec(np.radians(rot_deg), np.zeros(3)) @ make_pose(np.eye(3), np.asarray(trans_m, float))
    return Calibration(gt.camera, d @ gt.T_cam_lidar)


def _assert_peak(frames, gt: Calibration) -> None:
    best = edge_alignment(frames, gt)
    for axis in range(3):
        rot = np.zeros(3)
        rot[axis] = 1.0
        assert edge_alignment(frames, _perturbed(gt, rot_deg=rot)) < best
        trans = np.zeros(3)
        trans[axis] = 0.2
        assert edge_alignment(frames, _perturbed(gt, trans_m=trans)) < best
    # the two most visible directions (pitch, yaw) fall clearly
    assert edge_alignment(frames, _perturbed(gt, rot_deg=(1, 0, 0))) < 0.93 * best
    assert edge_alignment(frames, _perturbed(gt, rot_deg=(0, 1, 0))) < 0.93 * best


def test_edge_points_are_near_side_of_depth_jumps():
    # a wall at 10 m with a pole at 5 m in front of it: the pole's rim points are edges
    az = np.radians(np.arange(-30, 30, 0.2))
    el = np.radians(np.linspace(-10, 5, 32))
    a, e = np.meshgrid(az, el)
    r = np.where(np.abs(a) < np.radians(2), 5.0, 10.0)
    pts = np.stack([r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e)], -1).reshape(-1, 3)
    edges = lidar_edge_points(pts, az_bins=1800, el_bins=32)
    rng = np.linalg.norm(edges, axis=1)
    assert len(edges) > 0 and np.allclose(rng, 5.0, atol=0.01)


def test_edge_alignment_peaks_at_ground_truth_kitti(kitti_day: Path):
    gt = load_ground_truth(f"kitti:{kitti_day}:image_02")
    drive = open_kitti_raw(next(kitti_day.glob("*_sync")))
    idx = (0, 15, 30, 45)
    frames = prepare_frames([drive[i].load_image() for i in idx], [drive[i].load_scan() for i in idx])
    _assert_peak(frames, gt)


@pytest.mark.slow
def test_edge_alignment_peaks_at_ground_truth_sim(tmp_path: Path):
    out = simulate_drive(tmp_path / "d", frames=2, seed=11, progress=False, sweep="instant")
    drive = open_folder(out)
    gt = Calibration.load(out / "ground_truth.yaml")
    frames = prepare_frames([f.load_image() for f in drive], [f.load_scan() for f in drive])
    _assert_peak(frames, gt)


def test_paired_gain_t_tells_a_gain_in_every_frame_from_one_within_the_frames_noise():
    before = np.column_stack([np.full(12, 400.0), np.full(12, 1000.0)])  # score 0.4 in each frame
    steady = before.copy()
    steady[:, 0] *= 1.01 + 0.002 * np.random.default_rng(0).standard_normal(12)
    assert paired_gain_t(before, steady) > 10
    # +2 % and -1.8 % in turn: the pooled score rises, the per-frame gains are noise.
    mixed = before.copy()
    mixed[:, 0] *= np.where(np.arange(12) % 2 == 0, 1.02, 0.982)
    assert pooled_score(mixed) > pooled_score(before)
    assert abs(paired_gain_t(before, mixed)) < 1
    assert np.isnan(paired_gain_t(before[:2], steady[:2]))  # two frames: cannot be told


def test_contours_hidden_behind_a_nearer_surface_are_not_seen_by_the_camera():
    # A wall 10 m ahead; a box 5 m ahead (0.25 m above the optical axis to 1 m below it), which
    # hides the wall's middle from the camera (a roof LiDAR, behind and above, sees over it).
    # Beside the box, on it, and just behind its face: seen; behind the camera: not in the image.
    cam = kitti_like_calibration().camera
    x, y = np.meshgrid(np.arange(-4.0, 4.0, 0.02), np.arange(-2.4, 2.8, 0.02))
    wall = np.stack([x.ravel(), y.ravel(), np.full(x.size, 10.0)], 1)
    bx, by = np.meshgrid(np.arange(-1.0, 1.0, 0.02), np.arange(-0.25, 1.0, 0.02))
    box = np.stack([bx.ravel(), by.ravel(), np.full(bx.size, 5.0)], 1)
    scan = np.concatenate([wall, box])
    query = np.array([[0.0, -0.2, 10.0], [0.0, 1.5, 10.0], [3.5, 0.0, 10.0], [0.5, 0.0, 5.0], [0.5, 0.0, 5.2],
                      [0.0, 0.0, -3.0]])
    assert seen_by_camera(query, scan, cam).tolist() == [False, False, True, True, True, False]
    # Without the box in the scan nothing is in front of any of them.
    assert seen_by_camera(query, wall, cam).tolist() == [True, True, True, True, True, False]


def test_edge_scores_count_only_the_contours_the_camera_sees():
    # The wall and box of the test above. Contour points on the box's face (edge strength 0.2
    # where they land) and on the wall behind the box (strength 1.0 there: the occluder's
    # edges, met by chance). Only the box's count; with no scan, all do.
    cam = kitti_like_calibration().camera
    calib = Calibration(cam, np.eye(4))
    x, y = np.meshgrid(np.arange(-4.0, 4.0, 0.02), np.arange(-2.4, 2.8, 0.02))
    wall = np.stack([x.ravel(), y.ravel(), np.full(x.size, 10.0)], 1)
    bx, by = np.meshgrid(np.arange(-1.0, 1.0, 0.02), np.arange(-0.25, 1.0, 0.02))
    box = np.stack([bx.ravel(), by.ravel(), np.full(bx.size, 5.0)], 1)
    on_box = np.stack([np.linspace(-0.8, 0.8, 9), np.full(9, 0.3), np.full(9, 5.0)], 1)
    behind = np.stack([np.linspace(-0.8, 0.8, 9), np.full(9, 0.0), np.full(9, 10.0)], 1)
    edge_map = np.zeros((cam.height, cam.width), np.float32)
    for pts, value in ((on_box, 0.2), (behind, 1.0)):
        uv, _ = cam.project(pts)
        for u, v in np.round(uv).astype(int):
            edge_map[v - 2:v + 3, u - 2:u + 3] = value
    points = np.concatenate([on_box, behind])
    scan = np.concatenate([wall, box]).astype(np.float32)
    seen = edge_scores([AlignmentFrame(edge_map, points, scan)], calib)
    assert seen[0, 1] == 9 and seen[0, 0] == pytest.approx(9 * 0.2, rel=1e-4)
    every = edge_scores([AlignmentFrame(edge_map, points)], calib)
    assert every[0, 1] == 18 and every[0, 0] == pytest.approx(9 * 1.2, rel=1e-4)
    # A camera 3 m to the side sees the wall behind the box; judged on the points seen at
    # ``calib`` it scores the same nine.
    moved = Calibration(cam, make_pose(np.eye(3), np.array([-3.0, 0.0, 0.0])))
    assert edge_scores([AlignmentFrame(edge_map, points, scan)], moved)[0, 1] == 18
    frame = [AlignmentFrame(edge_map, points, scan)]
    assert edge_scores(frame, moved, contours_seen(frame, calib))[0, 1] == 9
