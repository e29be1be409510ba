"""COLMAP's side of the initialization (init.colmap_io): its log kept quiet, its pixel convention."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pycolmap
import pytest

from camlidar.geometry.camera import Camera
from camlidar.init.colmap_io import bundle_adjustment, camera_from_colmap, colmap_log_level, colmap_opencv_params


def test_bundle_adjustment_is_quiet_unless_verbose_and_leaves_colmap_quiet(capfd):
    rec = pycolmap.Reconstruction()  # nothing to adjust: COLMAP logs its heading and an error
    opts = pycolmap.BundleAdjustmentOptions()
    try:
        colmap_log_level(verbose=False)
        bundle_adjustment(rec, opts)
        assert capfd.readouterr().err == ""
        # pycolmap's own call resets COLMAP's log to INFO (and logs through any threshold)...
        pycolmap.bundle_adjustment(rec, opts)
        assert "Global bundle adjustment" in capfd.readouterr().err
        assert pycolmap.logging.minloglevel == 0
        # ... the wrapper sets the threshold back after it.
        bundle_adjustment(rec, opts)
        assert pycolmap.logging.minloglevel == 2 and capfd.readouterr().err == ""
        colmap_log_level(verbose=True)
        bundle_adjustment(rec, opts, verbose=True)
        assert "Global bundle adjustment" in capfd.readouterr().err
        assert pycolmap.logging.minloglevel == 0
    finally:
        colmap_log_level(verbose=False)


def test_colmap_pixel_centres_are_half_a_pixel_off_ours():
    cam = Camera(721.5, 719.25, 609.5, 172.75, (-0.3, 0.1, 1e-3, -2e-4, 0.0), width=1242, height=375)
    params = [float(v) for v in colmap_opencv_params(cam).split(",")]
    assert params[2:4] == pytest.approx([cam.cx + 0.5, cam.cy + 0.5])
    back = camera_from_colmap(SimpleNamespace(params=np.array(params)), cam.width, cam.height)
    assert np.allclose(back.params, cam.params)
