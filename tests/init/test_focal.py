"""The starting focal length from the LiDAR's turns (init.focal) on synthetic billboard drives."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from camlidar.data.drive import Drive, Frame
from camlidar.geometry.camera import Camera
from camlidar.init.focal import focal_from_turns, turning_pairs
from fixtures.billboards import camera_path, make_billboards, write_drive

CAM = Camera(500.0, 500.0, 319.5, 239.5, width=640, height=480)


def test_focal_length_from_turns_matches_the_camera(tmp_path):
    # 0.8 m forward and 6 deg of yaw between frames: every consecutive pair turned enough.
    poses = camera_path(5, yaw_deg=(6.0,))
    drive = write_drive(tmp_path, make_billboards(np.random.default_rng(0)), CAM, poses)
    # The rig turns both sensors alike: the camera's own poses stand in for the LiDAR's.
    f, info = focal_from_turns(drive, poses)
    assert f is not None, info
    assert f == pytest.approx(CAM.fx, rel=0.02), info
    assert info["used_pairs"] == 4 and info["median_mismatch_deg"] < 0.2
    assert info["factor"] == pytest.approx(f / max(CAM.width, CAM.height))


def _grey_drive(tmp_path, n: int) -> Drive:
    frames = []
    for k in range(n):
        path = tmp_path / f"{k:06d}.png"
        cv2.imwrite(str(path), np.full((CAM.height, CAM.width, 3), 110, np.uint8))
        frames.append(Frame(k, path, tmp_path / f"{k:06d}.bin"))
    return Drive("grey", tmp_path, frames)


def test_no_estimate_without_turns_or_without_matches(tmp_path):
    # A straight drive: no pair turned by 5-30 deg, so no focal length (and no image is read).
    straight = camera_path(6)
    f, info = focal_from_turns(_grey_drive(tmp_path, 6), straight)
    assert f is None and info["pairs"] == [] and "0 frame pairs turned" in info["reason"]
    # Turns, but images without texture: no pair has features to match.
    f, info = focal_from_turns(_grey_drive(tmp_path, 6), camera_path(6, yaw_deg=(6.0,)))
    assert f is None and len(info["pairs"]) == 5 and "enough feature matches" in info["reason"]


def test_turning_pairs_take_the_shortest_pair_that_turned_enough_spread_over_the_drive():
    poses = camera_path(40, yaw_deg=(2.0,))
    pairs = turning_pairs(poses, min_deg=5.0, max_deg=30.0, max_pairs=8)
    assert len(pairs) == 8
    # 2 deg a frame: three frames apart is the first pair past 5 deg.
    assert all(j - i == 3 and a == pytest.approx(6.0) for i, j, a in pairs)
    starts = [i for i, _, _ in pairs]
    assert starts[0] == 0 and starts[-1] == 36  # the first and last candidates, the rest between
    assert turning_pairs(poses, min_deg=31.0, max_deg=40.0, max_gap=15) == []
