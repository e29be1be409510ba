"""Time per simulated frame (camera image + LiDAR scan), by preset.

Usage: .venv/bin/python benchmarks/bench_sim.py [--frames 5] [--presets kitti:hdl64 wide:os128 ...]

Prints wall-clock and process CPU time per frame, split into the camera render and the
LiDAR scan, after one warm-up frame (which also caches the lens's unprojected rays). The
target is <= 2 s per kitti/hdl64 frame on 2 cores. CPU time is shown because a shared
machine's wall time includes other processes' load.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from camlidar.geometry.transforms import invert
from camlidar.sim.drive import camera_preset, make_scene
from camlidar.sim.lidar import lidar_preset, simulate_scan
from camlidar.sim.render import RenderSettings, camera_rays, render_image


def bench(camera: str, lidar: str, frames: int, seed: int = 0) -> dict[str, float]:
    cam, model = camera_preset(camera), lidar_preset(lidar)
    t0 = time.perf_counter()
    scene = make_scene(seed, frames + 1, "turns")
    t_scene = time.perf_counter() - t0
    t0 = time.perf_counter()
    camera_rays(cam, True)
    t_rays = time.perf_counter() - t0
    settings = RenderSettings()
    rows = []
    for i in range(frames + 1):
        rng = np.random.default_rng(i)
        t_wl = scene.lidar_pose(i)
        w0, c0 = time.perf_counter(), time.process_time()
        render_image(scene.world, scene.caster, t_wl @ invert(scene.T_cam_lidar), cam, settings, rng)
        w1, c1 = time.perf_counter(), time.process_time()
        scan = simulate_scan(scene.world, scene.caster, t_wl, model, rng)
        w2, c2 = time.perf_counter(), time.process_time()
        if i > 0:  # the first frame is the warm-up
            rows.append((w1 - w0, c1 - c0, w2 - w1, c2 - c1, len(scan)))
    r = np.array(rows)
    return dict(scene_s=t_scene, rays_s=t_rays, faces=scene.world.n_faces, cam_wall=r[:, 0].mean(),
                cam_cpu=r[:, 1].mean(), lidar_wall=r[:, 2].mean(), lidar_cpu=r[:, 3].mean(), points=r[:, 4].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--presets", nargs="+", default=["kitti:hdl64"])
    args = ap.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cores: {os.cpu_count()}, load average at start: {load:.1f}")
    print(f"{'camera:lidar':<16}{'faces':>8}{'scene s':>9}{'camera s':>10}{'(cpu)':>8}{'lidar s':>9}{'(cpu)':>8}"
          f"{'frame s':>9}{'(cpu)':>8}{'points':>9}")
    for p in args.presets:
        cam, lid = p.split(":")
        r = bench(cam, lid, args.frames)
        print(f"{p:<16}{r['faces']:>8d}{r['scene_s']:>9.2f}{r['cam_wall']:>10.2f}{r['cam_cpu']:>8.2f}"
              f"{r['lidar_wall']:>9.2f}{r['lidar_cpu']:>8.2f}{r['cam_wall'] + r['lidar_wall']:>9.2f}"
              f"{r['cam_cpu'] + r['lidar_cpu']:>8.2f}{r['points']:>9.0f}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average at end: {load:.1f}")


if __name__ == "__main__":
    main()
