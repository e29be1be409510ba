"""How much of the surface adjustment's error along the optical axis the LiDAR odometry's poses
make (a diagnosis for issue #21, run by hand; simulated drives only: it reads their true poses).

With the true camera given (``calibrate --init CAMERA``, results_real_camera.md) the simulated
lever-arm drives still end +1.2 to +2.3 cm off along camera z, the turning ones from the surface
adjustment alone. For each drive, ``initialize`` runs as ``calibrate`` runs it with the camera
held (``diag_valley.capture``: its last surface adjustment's arguments are kept), and the
adjustment is solved again: as run; started at the ground truth; with the simulator's true LiDAR
poses (``poses.txt``, at the image times) in place of the odometry's, the local maps built again
along them from the same scans. Also the odometry's error per frame: after the best rigid fit
to the true trajectory (rms), and of each frame-to-frame step (median, max). The truth is read
here only. Each drive takes its ``initialize`` (1.5-3 min) and ~10 s per row:

    .venv/bin/python benchmarks/diag_tz_poses.py --work DIR [--only s42 s44 s41 s43]
"""

from __future__ import annotations

import numpy as np
from bench_real import diag_drives
from diag_valley import capture

import camlidar.init.initialize as ini
import camlidar.init.surface_ba as sba
from camlidar.geometry.transforms import invert, matrix_to_rotvec
from camlidar.init.structure import build_local_maps


def true_poses(root, n: int) -> np.ndarray:
    """The simulator's LiDAR poses (poses.txt: 3x4 rows at the scan stamps, the image times) in
    the odometry's world, the first frame's LiDAR frame."""
    rows = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)[:n]
    poses = np.concatenate([rows, np.tile([[[0.0, 0.0, 0.0, 1.0]]], (len(rows), 1, 1))], axis=1)
    return np.stack([invert(poses[0]) @ p for p in poses])


def pose_errors_cm(poses: np.ndarray, truth: np.ndarray, frames: list[int]) -> tuple[float, float, float]:
    """(rms position error after the best rigid fit, median and max frame-to-frame step error), cm."""
    a = np.array([poses[i][:3, 3] for i in frames])
    b = np.array([truth[i][:3, 3] for i in frames])
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    r = (u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt).T
    res = (a - ca) @ r.T + cb - b
    steps = [np.linalg.norm((invert(poses[i]) @ poses[i + 1])[:3, 3] - (invert(truth[i]) @ truth[i + 1])[:3, 3])
             for i in frames[:-1]]
    return 100 * float(np.sqrt((res ** 2).sum(1).mean())), 100 * float(np.median(steps)), 100 * float(np.max(steps))


def held_capture(root, camera) -> tuple[tuple, dict, object]:
    """``initialize`` as ``calibrate --init CAMERA`` runs it (the camera held): its last surface
    adjustment's (args, kwargs) and its result (``.drive``: the motion-compensated scans its
    maps were built from)."""
    real, kept = ini.initialize, {}

    def held(drive, *args, **kw):
        kept["result"] = real(drive, *args, **{**kw, "camera": camera, "hold_camera": True})
        return kept["result"]

    ini.initialize = held
    try:
        args, kw = capture(root)
    finally:
        ini.initialize = real
    return args, kw, kept["result"]


def rows_for(root, gt) -> tuple[tuple[float, float, float], list]:
    args, kw, init = held_capture(root, gt.camera)
    scans = init.drive
    sfm, maps, poses, camera, T, scale = args  # noqa: N806
    frames = sorted(maps)
    truth = true_poses(root, len(poses))
    odo = pose_errors_cm(poses, truth, list(range(frames[0], frames[-1] + 1)))
    maps_true = build_local_maps(frames, truth, lambda j: scans[j].load_scan(), view_dir=T[2, :3])
    return odo, [
        ("as run", sba.lidar_bundle_adjust(*args, **kw)),
        ("started at the truth", sba.lidar_bundle_adjust(sfm, maps, poses, camera, gt.T_cam_lidar, scale, **kw)),
        ("true poses", sba.lidar_bundle_adjust(sfm, maps_true, truth, camera, T, scale, **kw)),
        ("true poses, started at the truth",
         sba.lidar_bundle_adjust(sfm, maps_true, truth, camera, gt.T_cam_lidar, scale, **kw))]


def main() -> None:
    columns = ["drive", "odometry error: rms / steps median / max [cm]", "adjustment",
               "translation error x, y, z [cm]", "rotation [°]"]
    for name, root, gt in diag_drives(__doc__, ["s42", "s44", "s41", "s43"], columns):
        odo, rows = rows_for(root, gt)
        for i, (tag, r) in enumerate(rows):
            dt = (r.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3]) * 100
            dr = np.rad2deg(np.linalg.norm(matrix_to_rotvec(r.T_cam_lidar[:3, :3] @ gt.T_cam_lidar[:3, :3].T)))
            odo_cell = f"{odo[0]:.2f} / {odo[1]:.2f} / {odo[2]:.2f}" if i == 0 else ""
            print(f"| {name if i == 0 else ''} | {odo_cell} | {tag} | {dt[0]:+.2f}, {dt[1]:+.2f}, {dt[2]:+.2f} | "
                  f"{dr:.3f} |", flush=True)


if __name__ == "__main__":
    main()
