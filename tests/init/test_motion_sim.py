"""Motion compensation against the simulator's truth: a rolling sweep at 12 m/s, deskewed by
:func:`camlidar.init.motion.compensate`, must match the instant scan of the same instant within
the LiDAR's noise; the scan as recorded, a deskew with the wrong sign and one to the wrong
reference time must not."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from camlidar.data.drive import open_folder
from camlidar.geometry.camera import Camera
from camlidar.geometry.pointcloud import estimate_normals
from camlidar.geometry.sweep import SWEEPS, deskew
from camlidar.init.motion import compensate
from camlidar.init.odometry import scan_times
from camlidar.sim.drive import simulate_drive
from camlidar.sim.lidar import LidarModel

SENSOR = LidarModel("test32", tuple(np.linspace(2.0, -24.0, 32)), 1200, range_noise=0.02, sweep=SWEEPS["hdl64"])
CAMERA = Camera(200.0, 200.0, 159.5, 59.5, width=320, height=120)
FRAMES, K = 7, 3


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    out = {}
    for sweep in ("rolling", "instant"):
        out[sweep] = open_folder(simulate_drive(root / sweep, frames=FRAMES, seed=5, camera=CAMERA, lidar=SENSOR,
                                                trajectory="straight", speed=12.0, sweep=sweep, progress=False))
    return out


def _facing_error(points: np.ndarray, reference: np.ndarray) -> float:
    """Median point-to-plane distance to ``reference`` over the surfaces that face the direction
    of travel (x): the ones the motion moves the points off; the ground and the house fronts
    along the street hide it."""
    near = np.linalg.norm(reference, axis=1) < 40
    ref = reference[near]
    tree = cKDTree(ref)
    normals, flat = estimate_normals(ref, tree=tree)
    d, j = tree.query(points, distance_upper_bound=1.0)
    ok = np.isfinite(d)
    j, p = j[ok], points[ok]
    use = flat[j] & (np.abs(normals[j, 0]) > 0.7)
    assert use.sum() > 200
    return float(np.median(np.abs(np.einsum("ij,ij->i", p[use] - ref[j[use]], normals[j[use]]))))


def test_deskewed_rolling_scan_matches_the_instant_scan(drives):
    rolling, instant = drives["rolling"], drives["instant"]
    assert rolling[0].point_times_from == "time column" and instant[0].point_times_from == "none"
    motion = compensate(rolling)
    assert motion.report["motion_compensation"]
    assert motion.report["motion_per_sweep_m"]["median"] == pytest.approx(1.2, abs=0.1)
    reference = instant[K].load_points()
    good = _facing_error(motion.drive[K].load_points(), reference)
    pts, dt = rolling[K].load_raw()
    pts = pts[:, :3].astype(np.float64)
    times = scan_times(rolling)
    as_recorded = _facing_error(pts, reference)
    wrong_sign = _facing_error(deskew(pts, -dt, times, motion.poses, K, times[K]), reference)
    wrong_ref = _facing_error(deskew(pts, dt, times, motion.poses, K, times[K] - 0.05), reference)
    assert good < 0.03, good  # the range noise is 2 cm
    for bad in (as_recorded, wrong_sign, wrong_ref):
        assert bad > 2 * good and bad > 0.05, (good, as_recorded, wrong_sign, wrong_ref)


def test_compensation_off_or_without_times_keeps_the_scans(drives):
    for drive, enabled in ((drives["rolling"], False), (drives["instant"], True)):
        motion = compensate(drive, enabled=enabled)
        assert not motion.report["motion_compensation"] and motion.drive is drive
        np.testing.assert_array_equal(motion.drive[K].load_scan(), drive[K].load_scan())


def test_a_drive_that_does_not_move_is_refused_after_the_odometry(drives, tmp_path):
    import shutil

    from camlidar.errors import CamlidarError
    from camlidar.init.initialize import initialize

    src = drives["instant"]
    (tmp_path / "images").mkdir()
    (tmp_path / "scans").mkdir()
    for i in range(5):  # every image and scan a copy of the first
        shutil.copyfile(src[0].image_path, tmp_path / "images" / f"{i:06d}.png")
        shutil.copyfile(src[0].scan_path, tmp_path / "scans" / f"{i:06d}.bin")
    with pytest.raises(CamlidarError, match=r"measured 0\.\d\d m of travel over 5 frames"):
        initialize(open_folder(tmp_path), progress=False)
