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


def _textured_views(folder, n: int = 6, seed: int = 0) -> None:
    """``n`` crops sliding across one random texture: SIFT finds and matches features between them."""
    import cv2

    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (240, 240 + 12 * n)).astype(np.float32), (0, 0), 1.5)
    folder.mkdir()
    for k in range(n):
        cv2.imwrite(str(folder / f"{k:06d}.png"), np.clip(texture[:, 12 * k:12 * k + 240], 0, 255).astype(np.uint8))


def _tables(db) -> dict:
    import sqlite3

    con = sqlite3.connect(str(db))
    try:
        return {t: sorted(con.execute(f"SELECT * FROM {t}"), key=lambda r: r[:2])
                for t in ("images", "keypoints", "descriptors", "frame_data", "matches", "two_view_geometries")}
    finally:
        con.close()


def test_images_numbered_by_name_give_the_same_matches_whatever_order_the_features_were_done_in(tmp_path):
    import sqlite3

    from camlidar.init.colmap_io import extract_features, match_exhaustive, number_images_by_name

    images = tmp_path / "images"
    _textured_views(images)
    extract_features(tmp_path / "one.db", images, None, num_threads=1)
    match_exhaustive(tmp_path / "one.db", 1, seed=0)
    reference = _tables(tmp_path / "one.db")
    assert len(reference["two_view_geometries"]) == 15 and sum(r[1] for r in reference["two_view_geometries"]) > 100
    # Several threads finish the images in any order; the database then numbers them so.
    extract_features(tmp_path / "mixed.db", images, None, num_threads=1)
    con = sqlite3.connect(str(tmp_path / "mixed.db"))
    with con:
        for table, column in (("images", "image_id"), ("keypoints", "image_id"), ("descriptors", "image_id"),
                              ("frame_data", "frame_id"), ("frame_data", "data_id")):
            con.execute(f"UPDATE {table} SET {column} = 100 - {column}")  # 1..6 -> 99..94: reversed
    assert [r[0] for r in con.execute("SELECT image_id FROM images ORDER BY name")] == list(range(99, 93, -1))
    con.close()
    number_images_by_name(tmp_path / "mixed.db")
    match_exhaustive(tmp_path / "mixed.db", 2, seed=0)
    assert _tables(tmp_path / "mixed.db") == reference
    # And with every core from the start (extract_features renumbers after it).
    extract_features(tmp_path / "all.db", images, None, num_threads=2)
    match_exhaustive(tmp_path / "all.db", 2, seed=0)
    assert _tables(tmp_path / "all.db") == reference
