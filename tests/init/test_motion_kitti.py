"""Motion compensation on a real drive: KITTI 2011-09-26 drive 0009 (11 m/s, raw scans).

At the day's ground-truth calibration (evaluation only), the compensated scans must agree
better with the image edges than the scans as recorded (benchmarks/results_sweep_kitti.md:
+0.0121 per frame over all 51 frames, better on 45). A deskew with the wrong sign or the
wrong reference time loses that gain.
"""

from dataclasses import replace

import numpy as np
import pytest

from camlidar.alignment import edge_scores, prepare_frames
from camlidar.data.drive import Compensation, Drive
from camlidar.data.kitti import load_ground_truth, open_kitti_raw
from camlidar.init.motion import compensate
from camlidar.init.odometry import scan_times


@pytest.fixture(scope="module")
def drive_0009(kitti_day):
    d = kitti_day / "2011_09_26_drive_0009_sync"
    if not d.is_dir():
        pytest.skip("drive 0009 is not in ../shared")
    drive = open_kitti_raw(d)
    return Drive(drive.name, drive.root, drive.frames[18:32], drive.layout), load_ground_truth(f"kitti:{kitti_day}")


def _per_frame(images, drive, gt) -> np.ndarray:
    sc = edge_scores(prepare_frames(images, [f.load_points() for f in drive]), gt)
    return sc[:, 0] / np.maximum(sc[:, 1], 1)


def test_compensated_scans_agree_better_with_the_image(drive_0009):
    drive, gt = drive_0009
    motion = compensate(drive)
    assert motion.report["motion_compensation"] and motion.report["point_times"] == "azimuth model"
    assert 0.9 < motion.report["motion_per_sweep_m"]["median"] < 1.3  # 11 m/s
    images = [f.load_image() for f in drive]
    inner = slice(2, -2)  # the ends of this excerpt extrapolate the motion
    raw = _per_frame(images, drive, gt)[inner]
    comp = _per_frame(images, motion.drive, gt)[inner]
    assert (comp - raw).mean() > 0.005 and (comp > raw).mean() >= 0.7
    # The same deskew with the times reversed (the wrong sign), or to the sweep's start
    # instead of the image's time, is worse than the right one.
    times = scan_times(drive)
    wrong_sign = Drive(drive.name, drive.root, [
        replace(f, sweep=replace(f.sweep, spin=-f.sweep.spin), compensation=Compensation(times, motion.poses, k,
                                                                                       f.image_time))
        for k, f in enumerate(drive)], drive.layout)
    wrong_ref = Drive(drive.name, drive.root, [
        replace(f, compensation=Compensation(times, motion.poses, k, f.sweep_span[0])) for k, f in enumerate(drive)],
        drive.layout)
    for bad in (wrong_sign, wrong_ref):
        assert (comp - _per_frame(images, bad, gt)[inner]).mean() > 0.004
