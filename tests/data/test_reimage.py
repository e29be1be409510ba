"""Re-imaging a drive through another lens keeps the ground truth exact."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from camlidar.data.calibration import Calibration
from camlidar.data.drive import open_folder, read_image
from camlidar.data.reimage import filling_lens, reimage_drive
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import transform_points


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return cv2.remap(grey, uv[:, 0].astype(np.float32)[:, None], uv[:, 1].astype(np.float32)[:, None],
                     cv2.INTER_LINEAR)[:, 0]


def test_filling_lens_leaves_no_black_border():
    src = Camera(721.5, 721.5, 609.6, 172.9, width=1242, height=375)
    lens = filling_lens(src, (-0.28, 0.09, 0.0008, -0.0006, -0.015))
    assert lens.fx > src.fx  # barrel distortion must zoom in to fill the frame
    from camlidar.geometry.remap import remap_maps

    _, _, valid = remap_maps(src, lens)
    assert valid.mean() > 0.999
    lens_tight = Camera(lens.fx * 0.97, lens.fy * 0.97, lens.cx, lens.cy, lens.distortion, width=1242, height=375)
    _, _, valid2 = remap_maps(src, lens_tight)
    assert valid2.mean() < valid.mean()  # the focal found is the smallest that fills


def test_reimaged_kitti_frame_matches_its_new_ground_truth(kitti_day: Path, tmp_path: Path):
    from camlidar.data.kitti import load_ground_truth

    drive_dir = next(kitti_day.glob("*_sync"))
    gt = load_ground_truth(f"kitti:{kitti_day}:image_02")
    lens = filling_lens(gt.camera, (-0.3, 0.1, 0.001, -0.0005, -0.02))
    out = reimage_drive(drive_dir, gt, lens, tmp_path / "lens", frames=[0], progress=False)
    new = open_folder(out)
    new_gt = Calibration.load(out / "ground_truth.yaml")
    assert new_gt.camera == lens
    original = read_image(drive_dir / "image_02" / "data" / "0000000000.png")
    warped = new[0].load_image()
    pts = transform_points(gt.T_cam_lidar, new[0].load_scan()[:, :3])
    uv_old, ok_old = gt.camera.project(pts, in_image=True)
    uv_new, ok_new = lens.project(pts, in_image=True)
    ok = ok_old & ok_new
    ok &= (uv_new[:, 0] > 2) & (uv_new[:, 0] < lens.width - 3) & (uv_new[:, 1] > 2) & (uv_new[:, 1] < lens.height - 3)
    diff = np.abs(_bilinear(original, uv_old[ok]) - _bilinear(warped, uv_new[ok]))
    # The same 3-D points land on the same scene content in both images, up to resampling.
    assert np.median(diff) < 2.0, np.median(diff)
    wrong = Camera(lens.fx, lens.fy, lens.cx + 4, lens.cy, lens.distortion, width=lens.width, height=lens.height)
    uv_wrong, _ = wrong.project(pts[ok])
    diff_wrong = np.abs(_bilinear(original, uv_old[ok]) - _bilinear(warped, uv_wrong))
    assert np.median(diff_wrong) > 1.5 * np.median(diff)


def test_reimaged_drive_keeps_the_points_times(kitti_day: Path, tmp_path: Path):
    from camlidar.data.kitti import load_ground_truth, open_kitti_raw

    drive_dir = next(kitti_day.glob("*_sync"))
    gt = load_ground_truth(f"kitti:{kitti_day}:image_02")
    lens = filling_lens(gt.camera, (-0.3, 0.1, 0.001, -0.0005, -0.02))
    out = reimage_drive(drive_dir, gt, lens, tmp_path / "lens", frames=[0, 1], progress=False)
    new, source = open_folder(out), open_kitti_raw(drive_dir)
    assert (out / "lidar.yaml").is_file() and new[1].point_times_from == "time column"
    pts, t = new[1].load_raw()
    pts0, t0 = source[1].load_raw()
    np.testing.assert_array_equal(pts, pts0)
    np.testing.assert_allclose(t, t0, atol=1e-6)  # float32 seconds relative to the scan's timestamp
    assert new[1].image_time - new[0].image_time == pytest.approx(source[1].image_time - source[0].image_time,
                                                                  abs=1e-5)
