"""Feature tracks over every frame of a stretch of the drive, triangulated with known camera poses.

SfM runs on N_init frames; the surface adjustment that follows holds every camera at the LiDAR
odometry's pose, so it can use every frame between them: COLMAP's features, sequential
matching and its point triangulator (poses fixed) give 3-4 times the observations, which
shrinks the principal point's scatter (benchmarks/results_init.md, session 10).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.drive import Drive
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert
from camlidar.init.sfm import SfMResult, colmap_opencv_params, model_tracks


def triangulate_tracks(drive: Drive, frames: list[int], camera: Camera, cam_poses: dict[int, np.ndarray],
                       overlap: int = 8, num_threads: int = 1, seed: int = 0, min_angle_deg: float = 0.5,
                       on_step=None) -> SfMResult:
    """Tracks over ``frames`` with the cameras held at ``cam_poses`` (camera-to-world, metres).

    Returns an :class:`SfMResult` in that world (scale 1) with the observations at full
    resolution, OpenCV pixel centres.
    """
    import pycolmap

    pycolmap.logging.minloglevel = 2
    with tempfile.TemporaryDirectory(prefix="camlidar_tracks_") as tmp:
        tmp_p = Path(tmp)
        img_dir = tmp_p / "images"
        img_dir.mkdir()
        names = {}
        for k in frames:
            name = f"{k:06d}.png"
            cv2.imwrite(str(img_dir / name), cv2.cvtColor(drive[k].load_image(), cv2.COLOR_RGB2BGR))
            names[name] = k
            if on_step:
                on_step()
        db = tmp_p / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "OPENCV"
        reader.camera_params = colmap_opencv_params(camera)
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = num_threads
        extraction.use_gpu = False
        pycolmap.extract_features(db, img_dir, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=extraction, device=pycolmap.Device.cpu)
        matching = pycolmap.FeatureMatchingOptions()
        matching.num_threads = num_threads
        matching.use_gpu = False
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = overlap
        pairing.quadratic_overlap = False
        verification = pycolmap.TwoViewGeometryOptions()
        verification.ransac.random_seed = seed
        pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing,
                                  verification_options=verification, device=pycolmap.Device.cpu)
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
        options = pycolmap.IncrementalPipelineOptions()
        options.triangulation.min_angle = min_angle_deg
        options.mapper.filter_min_tri_angle = min_angle_deg
        out = tmp_p / "model"
        out.mkdir()
        rec = pycolmap.triangulate_points(rec, db, img_dir, out, options=options)
    points, errors, observations = model_tracks(rec, names)
    reproj = float(rec.compute_mean_reprojection_error()) if len(points) else float("nan")
    return SfMResult(camera, {k: cam_poses[k] for k in frames}, points, reproj, len(frames),
                     observations=observations, point_errors=errors)
