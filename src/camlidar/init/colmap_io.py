"""COLMAP's side of the initialization: images into a database, features, matches, models out as arrays.

Both the SfM (:mod:`camlidar.init.sfm`) and the dense tracks (:mod:`camlidar.init.tracks`)
go through here, so they read COLMAP's models, cameras and pixels one way: COLMAP puts the
image corner at (0, 0), so its pixel centres are at +0.5; ours are at integers.

pycolmap is imported at the top here, in :mod:`~camlidar.init.mapping` and in
:mod:`~camlidar.init.tracks` (the modules whose job is COLMAP): ~0.7-1.5 s, paid by whoever
imports the initialization; the CLI imports the pipeline only inside the commands that run it.

COLMAP's log. pycolmap logs through glog, INFO and up to stderr: :func:`colmap_log_level`
sets the threshold. But every ``pycolmap.bundle_adjustment`` builds a COLMAP ``OptionManager``,
which resets glog to INFO (pycolmap 4.2: ``pycolmap.logging.minloglevel`` reads 0 after the
call) and logs two lines whatever the threshold; everything after it then logged its INFO
lines (2867 lines on the small drive of tests/init/test_initialize_sim.py, none of them
ours). So :func:`bundle_adjustment` sends that call's stderr to /dev/null (its errors too:
the outcome of each adjustment is checked by the caller) and sets the threshold again after it.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.drive import Drive
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert
from camlidar.init._colmap import pycolmap

# glog severities: 0 INFO, 1 WARNING, 2 ERROR. Quiet keeps COLMAP's errors.
_QUIET_LEVEL = 2


def colmap_log_level(verbose: bool) -> None:
    """COLMAP's log on stderr: all of it with ``verbose``, else its errors only."""
    pycolmap.logging.minloglevel = 0 if verbose else _QUIET_LEVEL


_silence_lock = threading.Lock()
_silence = {"depth": 0, "saved": -1}  # how many callers want stderr silenced; the real one meanwhile


@contextmanager
def _stderr_silenced(active: bool) -> Iterator[None]:
    """Send the process' stderr (file descriptor 2, where glog writes) to /dev/null while active.

    Counted under a lock: the mapping tries run in threads (camlidar.init.mapping), and two
    plain dup/dup2 pairs interleaved would leave the second caller restoring /dev/null."""
    if not active:
        yield
        return
    with _silence_lock:
        if _silence["depth"] == 0:
            sys.stderr.flush()
            _silence["saved"] = os.dup(2)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            os.close(devnull)
        _silence["depth"] += 1
    try:
        yield
    finally:
        with _silence_lock:
            _silence["depth"] -= 1
            if _silence["depth"] == 0:
                os.dup2(_silence["saved"], 2)
                os.close(_silence["saved"])


def bundle_adjustment(rec, opts, verbose: bool = False) -> None:
    """``pycolmap.bundle_adjustment(rec, opts)``, quiet unless ``verbose`` (see the module doc)."""
    with _stderr_silenced(not verbose):
        pycolmap.bundle_adjustment(rec, opts)
        # Still silenced: another thread's mapping logs nothing between the reset and this.
        colmap_log_level(verbose)


def camera_from_colmap(cam, width: int, height: int) -> Camera:
    """A COLMAP OPENCV camera as ours (k3 = 0)."""
    fx, fy, cx, cy, k1, k2, p1, p2 = [float(v) for v in cam.params[:8]]
    # COLMAP puts the image corner at (0, 0), so its pixel centres are at +0.5; ours are integers.
    return Camera(fx, fy, cx - 0.5, cy - 0.5, (k1, k2, p1, p2, 0.0), width=width, height=height)


def colmap_opencv_params(cam: Camera) -> str:
    """``cam`` as COLMAP's OPENCV parameter string (its pixel centres are at +0.5)."""
    return ",".join(f"{v:.9g}" for v in [cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5, *cam.distortion[:4]])


def model_tracks(rec, names: dict[str, int], scale: float = 1.0):
    """A COLMAP model's points (M,3), their errors (M,) and frame -> (point rows, pixels).

    Pixels and errors are multiplied by ``scale`` (SfM on downscaled images) and moved to
    OpenCV's pixel centres: u = u_colmap * scale - 0.5 (see camera_from_colmap).
    """
    point_ids = list(rec.points3D.keys())
    row = {pid: i for i, pid in enumerate(point_ids)}
    points = np.array([rec.points3D[p].xyz for p in point_ids]) if point_ids else np.zeros((0, 3))
    errors = np.array([rec.points3D[p].error for p in point_ids]) * scale
    observations = {}
    for img in rec.images.values():
        if not img.has_pose:
            continue
        obs = [(row[p2.point3D_id], p2.xy) for p2 in img.points2D if p2.has_point3D()]
        idx = np.array([o[0] for o in obs], dtype=np.int64)
        xy = np.array([o[1] for o in obs], dtype=np.float64).reshape(-1, 2) * scale - 0.5
        observations[names[img.name]] = (idx, xy)
    return points, errors, observations


def _pose_matrix(image) -> np.ndarray:
    cfw = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    m = np.eye(4)
    m[:3, :4] = np.asarray(cfw.matrix())
    return invert(m)


def model_poses(rec, names: dict[str, int]) -> dict[int, np.ndarray]:
    """Frame index -> camera-to-world pose of every registered image of a COLMAP model."""
    return {names[img.name]: _pose_matrix(img) for img in rec.images.values() if img.has_pose}


def write_images(drive: Drive, frames: list[int], img_dir: Path, size: tuple[int, int] | None = None,
                 on_frame: Callable[[], None] | None = None) -> dict[str, int]:
    """The frames' images as PNG files in ``img_dir`` (resized to ``size`` = (w, h) when given).

    Returns file name -> frame index.
    """
    names = {}
    for k in frames:
        img = drive[k].load_image()
        if size is not None:
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        name = f"{k:06d}.png"
        cv2.imwrite(str(img_dir / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        names[name] = k
        if on_frame:
            on_frame()
    return names


def extract_features(db: Path, img_dir: Path, camera_params: str | None, num_threads: int) -> None:
    """SIFT features of every image into ``db``, one shared OPENCV camera (started at ``camera_params``
    when given, COLMAP's parameter string), on the CPU."""
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "OPENCV"
    if camera_params is not None:
        reader.camera_params = camera_params
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads  # see _matching_options: one thread for repeatable runs
    extraction.use_gpu = False
    pycolmap.extract_features(db, img_dir, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)


def _matching_options(num_threads: int):
    matching = pycolmap.FeatureMatchingOptions()
    # One thread and a fixed RANSAC seed: with several, the pairs' order and the
    # verification's random draws change from run to run, and so did the whole
    # initialization (the same straight drive gave fy +0.4 % in one run, -22 % in the next).
    # Tried again with 2 threads and the images renumbered by name afterwards (they come out
    # numbered in the order the threads finish): keypoints, matches and two-view geometries
    # were byte-identical to one thread's in 8 of 8 databases of KITTI 0009, ~30 s faster,
    # yet in a benchmark run KITTI 0009 mapped to fx 694 instead of 765 (29.7 cm off instead
    # of 3.8) and KITTI 0000 to 1463 instead of 542, while another whole run and three SfM
    # runs of 0009 were unaffected; cause not found. So one thread stays.
    matching.num_threads = num_threads
    matching.use_gpu = False
    return matching


def _verification_options(seed: int):
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = seed
    return verification


def match_exhaustive(db: Path, num_threads: int, seed: int) -> None:
    """Every image pair matched and verified (CPU, RANSAC seeded)."""
    pycolmap.match_exhaustive(db, matching_options=_matching_options(num_threads),
                              verification_options=_verification_options(seed), device=pycolmap.Device.cpu)


def match_sequential(db: Path, num_threads: int, seed: int, overlap: int) -> None:
    """Each image matched with the ``overlap`` next ones and verified (CPU, RANSAC seeded)."""
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = overlap
    pairing.quadratic_overlap = False
    pycolmap.match_sequential(db, matching_options=_matching_options(num_threads), pairing_options=pairing,
                              verification_options=_verification_options(seed), device=pycolmap.Device.cpu)


def set_camera_row(db: Path, camera_params: str) -> None:
    """The database's camera as :func:`extract_features` with ``camera_params`` writes it: those
    parameters (parsed as COLMAP parses them, to the nearest double) and a prior focal length."""
    params = np.array([float(v) for v in camera_params.split(",")], dtype=np.float64)
    db_h = pycolmap.Database.open(str(db))
    for cam_db in db_h.read_all_cameras():
        cam_db.params = params
        cam_db.has_prior_focal_length = True
        db_h.update_camera(cam_db)
    db_h.close()


def set_start(db: Path, factor: float | None, w: int, h: int, params: np.ndarray | None = None) -> None:
    """Set the database camera to a pinhole start with focal ``factor`` x the longer side
    (or to the OPENCV ``params``, COLMAP's convention, when given)."""
    if factor is None and params is None:
        return
    db_h = pycolmap.Database.open(str(db))
    for cam_db in db_h.read_all_cameras():
        if params is not None:
            cam_db.params = np.asarray(params, dtype=np.float64)
        else:
            f0 = factor * max(w, h)
            cam_db.params = np.array([f0, f0, w / 2 - 0.5, h / 2 - 0.5, 0, 0, 0, 0], dtype=np.float64)
        # A "prior" focal makes the mapper trust it (calibrated two-view geometry at the start).
        cam_db.has_prior_focal_length = True
        db_h.update_camera(cam_db)
    db_h.close()
