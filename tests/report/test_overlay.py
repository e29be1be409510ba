"""The LiDAR overlay: projection of a scan and depth-coloured drawing."""

from __future__ import annotations

import numpy as np
import pytest

from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose
from camlidar.report.overlay import depth_colors, draw_lidar_overlay, project_scan

# LiDAR x forward, y left, z up -> camera x right, y down, z forward.
R_CL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
CALIB = Calibration(Camera(100, 100, 49.5, 29.5, width=100, height=60), make_pose(R_CL, [0, 0, 0]))


def test_project_scan():
    pts = np.array([[10.0, 0, 0, 0.5], [-10.0, 0, 0, 0.5], [10.0, 100.0, 0, 0.1], [5.0, 0.5, -0.25, 0.0]])
    uv, depth, mask = project_scan(CALIB, pts)
    assert uv.shape == (4, 2) and depth.tolist() == [10.0, -10.0, 10.0, 5.0]
    assert mask.tolist() == [True, False, False, True]
    assert np.allclose(uv[0], [49.5, 29.5]) and np.allclose(uv[3], [49.5 - 10.0, 29.5 + 5.0])
    _, _, mask_all = project_scan(CALIB, pts, in_image=False)
    assert mask_all.tolist() == [True, False, True, True]  # off the image, but in front
    with pytest.raises(ValueError):
        project_scan(Calibration(None, np.eye(4)), pts)


def test_draw_overlay_is_pure_and_near_points_win():
    img = np.full((60, 100, 3), 40, np.uint8)
    uv = np.array([[20.0, 20.0], [20.0, 20.0], [70.2, 40.7], [np.nan, 3.0], [5.0, 5.0]])
    depth = np.array([50.0, 2.0, 30.0, 10.0, -1.0])
    out = draw_lidar_overlay(img, uv, depth, max_depth=60.0, radius=1)
    assert np.all(img == 40) and out is not img  # the input is untouched
    near, mid = depth_colors(np.array([2.0, 30.0]), 60.0)
    assert out[20, 20].tolist() == near.tolist()  # the nearer of two points on one pixel is on top
    assert out[41, 70].tolist() == mid.tolist()  # rounded to the nearest pixel centre
    assert out[20, 21].tolist() == near.tolist() and out[20, 23].tolist() == [40, 40, 40]  # radius 1
    assert out[5, 5].tolist() == [40, 40, 40]  # behind the camera: not drawn
    changed = np.any(out != 40, axis=2)
    assert changed.sum() <= 2 * 9
    single = draw_lidar_overlay(img, uv, depth, radius=0)
    assert np.any(single != 40, axis=2).sum() == 2


def test_depth_colours_run_from_red_to_blue():
    c = depth_colors(np.array([0.0, 30.0, 60.0, 500.0]), 60.0).astype(int)
    assert c[0, 0] > c[0, 2] and c[2, 2] > c[2, 0]  # near red, far blue
    assert c[2].tolist() == c[3].tolist()  # clipped beyond max_depth
