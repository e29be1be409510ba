"""SfM from SIFT features started ahead (init.sfm.SiftPrefetch): the model is the one without them."""

from __future__ import annotations

import numpy as np
import pytest

from camlidar.data.drive import open_folder
from camlidar.init.sfm import SiftPrefetch, run_sfm

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from camlidar.sim.drive import camera_preset, simulate_drive

    cam = camera_preset("pinhole").scaled(0.6)
    root = simulate_drive(tmp_path_factory.mktemp("prefetch") / "sim", frames=8, seed=2, camera=cam, lidar="vlp32",
                          trajectory="turns", progress=False, sweep="instant")
    return open_folder(root)


def test_prefetched_features_give_the_same_model_and_are_cleaned_up(drive):
    frames = list(range(8))
    plain = run_sfm(drive, frames)
    steps: list[str] = []
    ahead = SiftPrefetch(drive, frames)
    folder = ahead.folder
    pre = run_sfm(drive, frames, prefetched=ahead, on_step=steps.append)
    assert not folder.exists()  # run_sfm closed it
    assert steps[:2] == ["features", "matching"]  # the worker's steps reached the caller
    assert pre.timings["features_wait_s"] >= 0.0 and "features_s" in pre.timings
    assert plain.n_registered >= 6
    assert pre.camera == plain.camera
    assert sorted(pre.poses) == sorted(plain.poses)
    for k in plain.poses:
        assert np.array_equal(pre.poses[k], plain.poses[k])
    assert np.array_equal(pre.points, plain.points)


def test_features_of_other_frames_are_not_used(drive):
    other = SiftPrefetch(drive, [0, 2, 4, 6])
    res = run_sfm(drive, list(range(8)), prefetched=other)
    assert not other.folder.exists()
    assert "features_wait_s" not in res.timings  # SfM extracted its own
    assert res.n_input == 8
