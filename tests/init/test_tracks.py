"""Feature tracks triangulated with known camera poses (init.tracks) on a synthetic billboard drive."""

from __future__ import annotations

import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert
from camlidar.init.tracks import TrackFeatures, triangulate_tracks
from fixtures.billboards import camera_path, make_billboards, write_drive

CAM = Camera(400.0, 400.0, 239.5, 179.5, width=480, height=360)


def test_tracks_land_on_the_scene_and_reproject_onto_their_pixels(tmp_path):
    boards = make_billboards(np.random.default_rng(1))
    poses = camera_path(5, yaw_deg=(2.0, -1.0))
    drive = write_drive(tmp_path / "drive", boards, CAM, poses)
    frames = list(range(len(poses)))
    res = triangulate_tracks(drive, frames, CAM, {k: poses[k] for k in frames})

    assert len(res.points) > 300 and res.n_input == len(frames)
    assert all(np.array_equal(res.poses[k], poses[k]) for k in frames)
    assert set(res.observations) <= set(frames)
    views = np.zeros(len(res.points), dtype=int)
    for idx, _ in res.observations.values():
        views[np.unique(idx)] += 1
    assert views.min() >= 2  # a triangulated point has two views at least
    # In metres, in the poses' world: on the billboards (distance to the nearest plane whose
    # rectangle holds the point), the boards 4-55 m away.
    loc = np.stack([b.local(res.points) for b in boards])
    inside = np.all((loc[:, :, :2] > -0.02) & (loc[:, :, :2] < 1.02), axis=2)
    off = np.where(inside, np.abs(loc[:, :, 2]), np.inf).min(axis=0)
    assert np.median(off) < 0.03, np.percentile(off, [50, 75, 90])
    assert np.mean(off < 0.10) > 2 / 3
    # The observations are in OpenCV pixel centres (COLMAP's are 0.5 px off): the points
    # project through the camera onto them without a bias.
    res_px = []
    for k, (idx, xy) in res.observations.items():
        t_cw = invert(poses[k])
        uv, ok = CAM.project(res.points[idx] @ t_cw[:3, :3].T + t_cw[:3, 3])
        res_px.append(uv[ok] - xy[ok])
    r = np.concatenate(res_px)
    assert np.all(np.abs(np.median(r, axis=0)) < 0.05) and np.median(np.linalg.norm(r, axis=1)) < 0.3
    assert res.mean_reprojection_px < 0.5
    assert len(res.point_errors) == len(res.points)


def test_features_extracted_ahead_give_the_same_tracks(tmp_path):
    boards = make_billboards(np.random.default_rng(2))
    poses = camera_path(5, yaw_deg=(2.0, -1.0))
    drive = write_drive(tmp_path / "drive", boards, CAM, poses)
    frames = list(range(len(poses)))
    cam_poses = {k: poses[k] for k in frames}
    plain = triangulate_tracks(drive, frames, CAM, cam_poses)
    ahead = TrackFeatures(drive, frames, CAM)
    pre = triangulate_tracks(drive, frames, CAM, cam_poses, prefetched=ahead)
    assert not ahead.folder.exists()  # closed by the tracks
    assert len(plain.points) > 300
    assert np.array_equal(pre.points, plain.points) and pre.mean_reprojection_px == plain.mean_reprojection_px
    assert all(np.array_equal(pre.observations[k][1], plain.observations[k][1]) for k in plain.observations)
    # Extracted before the camera was known: the tracks write its row, the same tracks again.
    blind = TrackFeatures(drive, frames, None)
    late = triangulate_tracks(drive, frames, CAM, cam_poses, prefetched=blind)
    assert not blind.folder.exists()
    assert np.array_equal(late.points, plain.points) and late.mean_reprojection_px == plain.mean_reprojection_px
    assert all(np.array_equal(late.observations[k][1], plain.observations[k][1]) for k in plain.observations)
    # Features of other frames (or another camera) are not taken: the tracks extract their own.
    other = TrackFeatures(drive, frames[:4], CAM)
    again = triangulate_tracks(drive, frames, CAM, cam_poses, prefetched=other)
    assert not other.folder.exists() and np.array_equal(again.points, plain.points)
