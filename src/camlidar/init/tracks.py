"""Feature tracks over every frame of a stretch of the drive, triangulated with known camera poses.

SfM runs on N_init frames; the surface adjustment that follows holds every camera at the LiDAR
odometry's pose, so it can use every frame between them: COLMAP's features, sequential
matching and its point triangulator (poses fixed) give 3-4 times the observations, which
shrinks the principal point's scatter (benchmarks/results_init.md, session 10).
"""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

import numpy as np

from camlidar.data.drive import Drive
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert
from camlidar.init._colmap import pycolmap
from camlidar.init.colmap_io import (
    colmap_log_level,
    colmap_opencv_params,
    extract_features,
    match_sequential,
    model_tracks,
    set_camera_row,
    write_images,
)
from camlidar.init.sfm import SfMResult
from camlidar.init.worker import Prefetch, Worker


def triangulate_tracks(drive: Drive, frames: list[int], camera: Camera, cam_poses: dict[int, np.ndarray],
                       overlap: int = 8, num_threads: int = 1, seed: int = 0, min_angle_deg: float = 0.5,
                       on_step=None, verbose: bool = False, prefetched: TrackFeatures | None = None) -> SfMResult:
    """Tracks over ``frames`` with the cameras held at ``cam_poses`` (camera-to-world, metres).

    Returns an :class:`SfMResult` in that world (scale 1) with the observations at full
    resolution, OpenCV pixel centres. ``verbose``: COLMAP's own log on stderr (else its errors
    only). ``prefetched``: these frames' features already under way (:class:`TrackFeatures`);
    used when they are of the same frames, camera and threads, closed in any case.
    """
    with PendingTracks(drive, frames, camera, cam_poses, overlap, num_threads, seed, min_angle_deg, on_step,
                       verbose, prefetched) as job:
        return job.result()


class PendingTracks:
    """:func:`triangulate_tracks` started in its worker process; :meth:`result` waits for it.

    The caller goes on meanwhile: the initialization builds the tracks' local maps on this core
    while COLMAP matches and triangulates on the other. :meth:`close` (also on leaving it as a
    context manager) ends the worker and removes its folder.
    """

    def __init__(self, drive: Drive, frames: list[int], camera: Camera, cam_poses: dict[int, np.ndarray],
                 overlap: int = 8, num_threads: int = 1, seed: int = 0, min_angle_deg: float = 0.5,
                 on_step=None, verbose: bool = False, prefetched: TrackFeatures | None = None) -> None:
        colmap_log_level(verbose)
        if prefetched is not None and not prefetched.serves(frames, camera, num_threads):
            prefetched.close()
            prefetched = None
        self.frames, self.camera, self.cam_poses = list(frames), camera, cam_poses
        self.features_ahead = prefetched is not None  # the extraction was TrackFeatures'
        self._stack = contextlib.ExitStack()
        try:
            if prefetched is not None:
                self._stack.callback(prefetched.close)
                tmp_p, img_dir, names = prefetched.folder, prefetched.img_dir, prefetched.names
                prefetched.wait_for(camera)
            else:
                tmp_p = Path(self._stack.enter_context(tempfile.TemporaryDirectory(prefix="camlidar_tracks_")))
                img_dir, names = _write_track_images(drive, frames, tmp_p, on_step)
            # COLMAP's calls do not return to Python for long: in a worker process, so that Ctrl-C
            # stops them and this folder is removed (camlidar.init.worker).
            self._worker = Worker(_tracks, tmp_p, img_dir, names, camera, cam_poses, overlap, num_threads, seed,
                                  min_angle_deg, verbose, prefetched is not None, work_dir=tmp_p)
            self._stack.callback(self._worker.stop)  # runs before the folder is removed
        except BaseException:
            self._stack.close()
            raise

    def result(self) -> SfMResult:
        points, errors, observations, reproj = self._worker.wait()
        return SfMResult(self.camera, {k: self.cam_poses[k] for k in self.frames}, points, reproj, len(self.frames),
                         observations=observations, point_errors=errors)

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> PendingTracks:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _write_track_images(drive: Drive, frames: list[int], folder: Path, on_step=None) -> tuple[Path, dict[str, int]]:
    img_dir = folder / "images"
    img_dir.mkdir()
    return img_dir, write_images(drive, frames, img_dir, on_frame=on_step)


class TrackFeatures(Prefetch):
    """The SIFT features of the dense tracks' frames, extracted in a worker process from now on.

    The frames are every one between SfM's first and last, the camera SfM's, on a drive with
    turns; the poses are known only after the structure alignment. SIFT does not look at the
    camera (it only fills the database's camera row), so ``camera`` may be None: the
    initialization then starts the extraction beside SfM's mapping, on the frames SfM was given,
    and :class:`PendingTracks` writes SfM's camera into the row before matching, the row
    extraction with that camera would have written (on the simulated demo drive SfM's single
    mapping try leaves the other core idle for ~45 s). The matching and triangulation follow
    in :func:`triangulate_tracks`, on the database the extraction would have written there.
    """

    def __init__(self, drive: Drive, frames: list[int], camera: Camera | None, num_threads: int = 1,
                 verbose: bool = False) -> None:
        super().__init__("camlidar_tracks_")
        self.key = (list(frames), num_threads)
        self.camera = camera
        try:
            self.img_dir, self.names = _write_track_images(drive, frames, self.folder)
            self.start(_features, self.folder / "database.db", self.img_dir,
                       None if camera is None else colmap_opencv_params(camera), num_threads, verbose)
        except BaseException:
            self.close()
            raise

    def serves(self, frames: list[int], camera: Camera | None, num_threads: int) -> bool:
        return self.key == (list(frames), num_threads) and (self.camera is None or camera is self.camera)

    def wait_for(self, camera: Camera) -> None:
        """Wait for the extraction; then the database's camera is ``camera``, as if extracted with it."""
        self.wait()
        if self.camera is None:
            set_camera_row(self.folder / "database.db", colmap_opencv_params(camera))


def _features(db: Path, img_dir: Path, camera_params: str | None, num_threads: int, verbose: bool) -> None:
    colmap_log_level(verbose)  # a fresh process: glog at its default
    extract_features(db, img_dir, camera_params, num_threads)


def _tracks(tmp_p: Path, img_dir: Path, names: dict[str, int], camera: Camera, cam_poses: dict[int, np.ndarray],
            overlap: int, num_threads: int, seed: int, min_angle_deg: float, verbose: bool, extracted: bool = False):
    """Features (unless ``extracted``: TrackFeatures did), sequential matches and triangulation:
    triangulate_tracks' worker. Returns the points, their errors, the observations and the mean
    re-projection error."""
    colmap_log_level(verbose)  # a fresh process: glog at its default
    db = tmp_p / "database.db"
    if not extracted:
        extract_features(db, img_dir, colmap_opencv_params(camera), num_threads)
    match_sequential(db, num_threads, seed, overlap)
    rec = _posed_model(db, names, cam_poses)
    rec = _triangulate(rec, db, img_dir, tmp_p / "model", min_angle_deg)
    points, errors, observations = model_tracks(rec, names)
    reproj = float(rec.compute_mean_reprojection_error()) if len(points) else float("nan")
    return points, errors, observations, reproj


def _posed_model(db: Path, names: dict[str, int], cam_poses: dict[int, np.ndarray]):
    """A COLMAP model of the database's images and keypoints, each camera at its given pose."""
    database = pycolmap.Database.open(str(db))
    rec = pycolmap.Reconstruction()
    cams = database.read_all_cameras()
    rec.add_camera_with_trivial_rig(cams[0])
    for img in database.read_all_images():
        kp = database.read_keypoints(img.image_id)[:, :2].astype(np.float64)
        w2c = invert(cam_poses[names[img.name]])
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=img.name, keypoints=kp, camera_id=img.camera_id, image_id=img.image_id),
            pycolmap.Rigid3d(pycolmap.Rotation3d(w2c[:3, :3]), w2c[:3, 3]))
    database.close()
    return rec


def _triangulate(rec, db: Path, img_dir: Path, out: Path, min_angle_deg: float):
    """COLMAP's point triangulator on the database's matches, the poses held."""
    options = pycolmap.IncrementalPipelineOptions()
    options.triangulation.min_angle = min_angle_deg
    options.mapper.filter_min_tri_angle = min_angle_deg
    out.mkdir()
    return pycolmap.triangulate_points(rec, db, img_dir, out, options=options)
