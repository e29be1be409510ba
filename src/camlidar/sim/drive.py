"""Simulated drives with exact ground truth: presets, the sensor rig, and writing a drive folder.

Output layout (the generic folder format plus evaluation-only ground truth)::

    OUT/images/000000.png …       rendered camera images (RGB)
    OUT/scans/000000.bin …        float32 x, y, z, intensity[, time] in the LiDAR frame
    OUT/lidar.yaml                rolling sweeps only: the scans' columns and the sweep model
    OUT/timestamps.txt            "image_time scan_time" per frame, seconds
    OUT/ground_truth.yaml         the camera and T_cam_lidar (calibration.yaml schema)
    OUT/poses.txt                 LiDAR pose in the world per frame, [R|t] row-major (12 numbers)
    OUT/depth/000000.npy …        with depth=True: float32 camera-frame Z per pixel, 0 = nothing hit

A rolling sweep (the default) measures each firing at its own time from the pose the car has
then (the trajectory's continuous pose), writes its points in the LiDAR frame of that instant
and their times as a fifth column, seconds relative to the scan's timestamp. The timestamp is
the instant the LiDAR faces forward, half-way through its sweep, when KITTI triggers the
camera: the image is rendered there, and poses.txt holds the LiDAR pose at that instant. An
instantaneous sweep casts every ray from that one pose (4 columns, no lidar.yaml), as after a
perfect motion compensation. ``time_offset`` shifts only the recorded image timestamps (a
camera clock running ahead of the LiDAR's), never what the image shows.

Each seed is a different world, rig offset, lighting and trajectory; the same arguments give
the same bytes (one thread of Embree per query, seeded generators everywhere).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rich.progress import Progress  # ~0.1-0.2 s to import, and only a progress bar needs it

from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.drive import write_scan
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.sweep import SweepModel
from camlidar.geometry.transforms import invert, make_pose, rotvec_to_matrix
from camlidar.sim.cars import Mover, make_movers, world_with_movers
from camlidar.sim.lidar import LidarModel, lidar_preset, simulate_scan
from camlidar.sim.mesh import World
from camlidar.sim.raycast import RayCaster
from camlidar.sim.render import RenderSettings, render_image
from camlidar.sim.trajectory import KINDS, Trajectory, make_trajectory
from camlidar.sim.world import build_world

# KITTI raw 2011-09-26 camera 02 (K_02, D_02), cropped from 1392x512 to the 1242x375 of the
# rectified images (the principal point moves by the crop offset, the lens stays the same).
CAMERA_PRESETS: dict[str, Camera] = {
    "kitti": Camera(959.791, 956.9251, 696.0217 - 75.0, 224.1806 - 68.5,
                    (-0.3691481, 0.1968681, 0.001353473, 0.0005677587, -0.06770705), width=1242, height=375),
    # A wide automotive lens with strong barrel distortion (~105° horizontal field of view).
    "wide": Camera(1000.0, 1000.0, 959.5, 599.5, (-0.3, 0.09, 0.0004, -0.0002, -0.01), width=1920, height=1200),
    # KITTI's rectified camera 02: no distortion.
    "pinhole": Camera(721.5377, 721.5377, 609.5593, 172.854, width=1242, height=375),
}

SWEEP_MODES = ("rolling", "instant")

# LiDAR (x forward, y left, z up) to camera (x right, y down, z forward): an axis permutation.
R_CAM_LIDAR_NOMINAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
LIDAR_HEIGHT = 1.73  # KITTI's Velodyne height above the road


def camera_preset(name: str) -> Camera:
    try:
        return CAMERA_PRESETS[name]
    except KeyError:
        raise CamlidarError(f"unknown camera preset '{name}': choose one of {', '.join(CAMERA_PRESETS)}") from None


# Where the LiDAR sits in the camera frame (x right, y down, z forward), metres: the rig
# presets of ``camlidar simulate --rig``. Real cars put the LiDAR on the roof, behind and
# above a camera at the windscreen: lever arms of 0.3-1.5 m (KITTI's is 0.27 m).
RIGS: dict[str, tuple[float, float, float]] = {
    "kitti": (0.0, -0.076, -0.272),  # KITTI: t = (-0.004, -0.076, -0.272)
    "roof": (0.0, -0.45, -0.9),  # LiDAR on the roof's centre, camera behind the windscreen
    "van": (0.25, -0.55, -1.35),  # a tall vehicle: 1.48 m, off the centre line
}


# Cameras around the front one (``camlidar simulate --cameras``): (yaw in degrees, positive to the
# right; position in the front camera's frame, metres). +-45 deg: each side camera shares ~20 deg
# of view with the front one (the KITTI lens sees 65 deg), as surround rigs overlap.
CAMERA_MOUNTS: dict[str, tuple[float, tuple[float, float, float]]] = {
    "front": (0.0, (0.0, 0.0, 0.0)),
    "left": (-45.0, (-0.45, 0.02, -0.25)),
    "right": (45.0, (0.45, 0.02, -0.25)),
}


def camera_folder(name: str) -> str:
    """The images folder of a simulated camera after the first (which writes ``images``)."""
    return f"images_{name}"


def mounted_camera(T_front_lidar: np.ndarray, name: str) -> np.ndarray:  # noqa: N803
    """T_cam_lidar of camera ``name`` (:data:`CAMERA_MOUNTS`) given the front camera's."""
    if name not in CAMERA_MOUNTS:
        raise CamlidarError(f"unknown camera '{name}': choose from {', '.join(CAMERA_MOUNTS)}")
    yaw, pos = CAMERA_MOUNTS[name]
    t_front_cam = make_pose(rotvec_to_matrix(np.array([0.0, np.radians(yaw), 0.0])), np.asarray(pos))
    return invert(t_front_cam) @ T_front_lidar


def parse_lever_arm(text: str) -> tuple[float, float, float]:
    """``X,Y,Z`` (metres, the LiDAR's position in the camera frame) -> a tuple; one clear error otherwise."""
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(np.isfinite(v)):
        raise CamlidarError(f"--lever-arm '{text}': expected X,Y,Z in metres (the LiDAR in the camera frame)")
    if float(np.linalg.norm(v)) > 3.0:
        raise CamlidarError(f"--lever-arm '{text}': {np.linalg.norm(v):.2f} m is not a car's rig (at most 3 m)")
    return v  # type: ignore[return-value]


def default_mounting(seed: int, rig: str = "kitti",
                     lever_arm: tuple[float, float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T_cam_lidar, T_vehicle_lidar) for a seed: a rig preset, with seed-dependent offsets.

    ``rig`` (:data:`RIGS`) places the LiDAR relative to the camera, moved by a few cm per seed
    (``kitti``: the camera ~0.27 m in front of and ~0.08 m below the LiDAR); ``lever_arm``
    gives that position exactly instead. The rotation is the nominal axis permutation
    followed by offsets of about a degree per axis, as on a real rig. The same random draws
    for every rig: a seed keeps its rotation whatever the rig.
    """
    if rig not in RIGS:
        raise CamlidarError(f"unknown rig '{rig}': choose one of {', '.join(RIGS)}")
    rng = np.random.default_rng([seed, 7])
    offsets = np.radians(rng.normal(0.0, 0.7, 3)) + np.radians([0.85, 0.0, 0.0]) * rng.uniform(0.5, 1.5)
    r = rotvec_to_matrix(offsets) @ R_CAM_LIDAR_NOMINAL
    jitter = np.array([rng.normal(0.0, 0.03), rng.normal(0.0, 0.02), rng.normal(0.0, 0.03)])
    t_lidar_in_cam = np.asarray(RIGS[rig]) + jitter if lever_arm is None else np.asarray(lever_arm, dtype=np.float64)
    T_cam_lidar = make_pose(r, t_lidar_in_cam)  # noqa: N806 - X_cam = R X_lidar + t: t is the LiDAR origin
    tilt = rotvec_to_matrix(np.radians(rng.normal(0.0, 0.3, 3)) * np.array([1, 1, 0]))
    T_vehicle_lidar = make_pose(tilt, np.array([0.0, 0.0, LIDAR_HEIGHT]))  # noqa: N806
    return T_cam_lidar, T_vehicle_lidar


@dataclass
class SimFrame:
    image: np.ndarray  # (H,W,3) uint8 RGB
    scan: np.ndarray  # (N,4) float32 x, y, z, intensity (LiDAR frame); (N,5) with time for a rolling sweep
    depth: np.ndarray  # (H,W) float32 camera Z, 0 where nothing is hit


@dataclass
class Scene:
    """A world with its ray caster, trajectory and rig: everything ``render_frame`` needs."""

    world: World
    caster: RayCaster
    trajectory: Trajectory
    T_cam_lidar: np.ndarray  # noqa: N815
    T_vehicle_lidar: np.ndarray  # noqa: N815

    movers: list[Mover] = field(default_factory=list)

    def lidar_pose(self, i: int) -> np.ndarray:
        return self.trajectory.poses[i] @ self.T_vehicle_lidar

    def lidar_pose_at(self, times: np.ndarray) -> np.ndarray:
        """T_world_lidar (N,4,4) at any absolute ``times`` (N,): the continuous trajectory's pose."""
        return self.trajectory.pose_at(times) @ self.T_vehicle_lidar

    def lidar_motion(self, i: int) -> Callable[[np.ndarray], np.ndarray]:
        """Frame ``i``'s LiDAR poses as a function of times relative to its timestamp (a rolling sweep's input)."""
        t_i = float(self.trajectory.times[i])
        return lambda dt: self.lidar_pose_at(t_i + np.asarray(dt, dtype=np.float64))

    def at_frame(self, i: int) -> tuple[World, RayCaster]:
        """The world and its ray caster at frame ``i`` (the static ones when nothing moves)."""
        if not self.movers:
            return self.world, self.caster
        w = world_with_movers(self.world, self.movers, float(self.trajectory.times[i]))
        return w, RayCaster(w.triangles)


def make_scene(seed: int, frames: int, trajectory: str = "turns", moving: int = 0,
               speed: float | None = None, rig: str = "kitti",
               lever_arm: tuple[float, float, float] | None = None) -> Scene:
    """Trajectory, world and rig for a seed (deterministic); ``moving`` cars in traffic; ``speed``
    the mean speed in m/s (None: the trajectory kind's own)."""
    traj = make_trajectory(trajectory, frames, np.random.default_rng([seed, 0]), speed)
    world = build_world(traj, seed)
    t_cl, t_vl = default_mounting(seed, rig, lever_arm)
    return Scene(world, RayCaster(world.triangles), traj, t_cl, t_vl, make_movers(world, moving, seed))


def render_frame(world: World, T_world_lidar: np.ndarray, camera: Camera, lidar: LidarModel,  # noqa: N803
                 T_cam_lidar: np.ndarray, rng: np.random.Generator | int = 0,  # noqa: N803
                 settings: RenderSettings | None = None, caster: RayCaster | None = None,
                 exposure: float = 1.0, lidar_noise: bool = True,
                 lidar_motion: Callable[[np.ndarray], np.ndarray] | None = None) -> SimFrame:
    """One synchronised camera image, LiDAR scan and depth image, in memory.

    The camera sees the world from ``T_world_lidar``. ``lidar_motion`` (times relative to the
    frame's (K,) -> LiDAR world poses (K,4,4), equal to ``T_world_lidar`` at 0, e.g.
    :meth:`Scene.lidar_motion`) makes the scan a rolling sweep (5 columns); None, an
    instantaneous scan from ``T_world_lidar``.
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    settings = settings or RenderSettings()
    caster = caster or RayCaster(world.triangles)
    T_world_cam = T_world_lidar @ invert(T_cam_lidar)  # noqa: N806
    image, depth = render_image(world, caster, T_world_cam, camera, settings, rng, exposure * world.lighting.exposure)
    scan = simulate_scan(world, caster, T_world_lidar if lidar_motion is None else lidar_motion, lidar, rng,
                         noise=lidar_noise)
    return SimFrame(image, scan, depth)


def _resolve_camera(camera: str | Camera) -> Camera:
    cam = camera_preset(camera) if isinstance(camera, str) else camera
    problems = cam.plausibility()
    if problems:
        raise CamlidarError(f"simulated camera is not a plausible lens: {'; '.join(problems)}")
    return cam


def _pose_line(t: np.ndarray) -> str:
    return " ".join(f"{v:.9e}" for v in t[:3, :4].ravel())


POSES_NOTE = ("the LiDAR pose in the world at each scan's timestamp (the instant it faces forward, "
              "half-way through its sweep), which is the true image exposure")


def lidar_yaml_text(sweep: SweepModel) -> str:
    """lidar.yaml of a rolling drive: the five float32 columns of its scans and the sweep model."""
    return ("# written by camlidar simulate\n"
            "fields: [x, y, z, intensity, time]   # float32 columns of scans/*.bin, in this order\n"
            "# time: seconds relative to the scan's timestamp (timestamps.txt, 2nd column); negative = before\n"
            f"sweep: {{period_s: {float(sweep.period_s)!r}, spin: {int(sweep.spin)}, "
            f"start_azimuth_deg: {float(sweep.start_azimuth_deg)!r}, "
            f"stamp_fraction: {float(sweep.stamp_fraction)!r}}}\n")


MAX_RENDER_WORKERS = 4  # each rebuilds the world (~1-2 s, ~0.5 GB)
MIN_FRAMES_PER_WORKER = 6  # below it a second world costs more than it saves


def render_workers(frames: int, workers: int | None = None) -> int:
    """How many processes render ``frames`` frames (None: one per core, bounded)."""
    if workers is not None:
        if workers < 1:
            raise CamlidarError(f"--workers must be at least 1, got {workers}")
        return min(workers, frames)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, MAX_RENDER_WORKERS, frames // MIN_FRAMES_PER_WORKER))


@dataclass
class _FrameJob:
    """What writing a frame needs beside the scene; picklable, for the render workers."""

    scene_args: tuple  # make_scene's arguments: a worker builds the same scene from them
    camera: Camera
    lidar: LidarModel
    settings: RenderSettings | None
    exposure_drift: np.ndarray  # (frames,)
    rolling: bool
    mounts: dict[str, np.ndarray]
    cameras: tuple[str, ...]
    depth: bool


def _write_frame(scene: Scene, job: _FrameJob, i: int, folder: Path) -> None:
    """Render frame ``i`` and write its image(s), scan (and depth) into ``folder``.

    Everything random comes from generators seeded by the seed and ``i``: a frame has the same
    bytes whichever process renders it and in whichever order."""
    seed = job.scene_args[0]
    t_wl = scene.lidar_pose(i)
    world_i, caster_i = scene.at_frame(i)
    fr = render_frame(world_i, t_wl, job.camera, job.lidar, scene.T_cam_lidar,
                      np.random.default_rng([seed, 100, i]), job.settings, caster_i,
                      exposure=float(job.exposure_drift[i]),
                      lidar_motion=scene.lidar_motion(i) if job.rolling else None)
    name = f"{i:06d}"
    ok, buf = cv2.imencode(".png", cv2.cvtColor(fr.image, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    (folder / "images" / f"{name}.png").write_bytes(buf.tobytes())
    for cam_name in job.cameras[1:]:
        t_world_cam = t_wl @ invert(job.mounts[cam_name])
        img, _ = render_image(world_i, caster_i, t_world_cam, job.camera, job.settings or RenderSettings(),
                              np.random.default_rng([seed, 300, i, job.cameras.index(cam_name)]),
                              float(job.exposure_drift[i]) * world_i.lighting.exposure)
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        (folder / camera_folder(cam_name) / f"{name}.png").write_bytes(buf.tobytes())
    write_scan(folder / "scans" / f"{name}.bin", fr.scan)
    if job.depth:
        np.save(folder / "depth" / f"{name}.npy", fr.depth)


def _render_frames(job: _FrameJob, frames: list[int], folder: Path,
                   on_step: Callable[[str], None] | None = None) -> None:
    """A render worker: the scene built again from its arguments, then ``frames`` written."""
    scene = make_scene(*job.scene_args)
    for i in frames:
        _write_frame(scene, job, i, folder)
        if on_step is not None:
            on_step(str(i))


def _render_all(job: _FrameJob, folder: Path, workers: int, on_frame: Callable[[], None] | None) -> Scene:
    """Every frame into ``folder``: this process takes every ``workers``-th frame, worker processes
    the others (the simulated demo drive, 24 frames on 2 cores: 74 s alone, 54 s in two). Returns
    this process' scene."""
    from camlidar.init.worker import Worker  # only a parallel render needs it

    n = len(job.exposure_drift)
    shares = [list(range(n))[w::workers] for w in range(workers)]

    def tick(_: str) -> None:
        if on_frame is not None:
            on_frame()

    with tempfile.TemporaryDirectory(prefix="camlidar_render_") as jobs:
        helpers: list = []
        try:
            for share in shares[1:]:
                helpers.append(Worker(_render_frames, job, share, folder, work_dir=Path(jobs), steps=True))
            scene = make_scene(*job.scene_args)
            for i in shares[0]:
                _write_frame(scene, job, i, folder)
                tick(str(i))
                for h in helpers:
                    h.running(tick)
            for h in helpers:
                h.wait(tick)
        finally:
            for h in helpers:
                h.stop()
    return scene


def simulate_drive(out: str | os.PathLike, frames: int = 20, seed: int = 0, camera: str | Camera = "kitti",
                   lidar: str | LidarModel = "hdl64", trajectory: str = "turns", depth: bool = False,
                   progress: bool = True, force: bool = False, settings: RenderSettings | None = None,
                   moving: int = 0, sweep: str = "rolling", speed: float | None = None,
                   time_offset: float = 0.0, rig: str = "kitti",
                   lever_arm: tuple[float, float, float] | None = None,
                   cameras: tuple[str, ...] = ("front",), workers: int | None = None) -> Path:
    """Simulate one drive and write it to ``out`` (see the module docstring). Returns the folder.

    ``sweep``: "rolling" (the default) or "instant" (the scans of earlier versions, byte for
    byte). ``speed``: the mean speed over the moving frames, m/s (None: the trajectory kind's
    own, 5-10 m/s). ``time_offset``: seconds added to the recorded image timestamps. ``rig``
    / ``lever_arm``: where the LiDAR sits relative to the camera (:func:`default_mounting`).
    ``cameras``: the cameras around the LiDAR (:data:`CAMERA_MOUNTS`; the first is where the rig
    places the LiDAR from); each writes its images to :func:`camera_folder` (``--camera`` of
    calibrate picks the folder) and its ground truth
    to ``ground_truth.yaml`` (the first) or ``ground_truth_NAME.yaml``. ``workers``: processes
    that render frames (None: :func:`render_workers`); the bytes are the same with any number.
    """
    out = Path(out)
    if frames < 1:
        raise CamlidarError(f"--frames must be at least 1, got {frames}")
    if trajectory not in KINDS:
        raise CamlidarError(f"unknown trajectory '{trajectory}': choose one of {', '.join(KINDS)}")
    cam = _resolve_camera(camera)
    model = lidar_preset(lidar) if isinstance(lidar, str) else lidar
    if out.exists() and any(out.iterdir()):
        if not force:
            raise CamlidarError(f"{out}: output folder exists and is not empty (use --force to overwrite)")
    if moving < 0:
        raise CamlidarError(f"--moving must be 0 or more, got {moving}")
    if sweep not in SWEEP_MODES:
        raise CamlidarError(f"unknown sweep '{sweep}': choose one of {', '.join(SWEEP_MODES)}")
    if speed is not None and not (np.isfinite(speed) and speed >= 0.0):
        raise CamlidarError(f"--speed must be 0 or more m/s, got {speed}")
    if not np.isfinite(time_offset):
        raise CamlidarError(f"--time-offset must be a finite number of seconds, got {time_offset}")
    # The world is built where the frames are rendered (_render_all): a worker builds its own
    # meanwhile instead of after this process (~4 s each for the demo drive).
    t_cam_lidar, _ = default_mounting(seed, rig, lever_arm)
    rolling = sweep == "rolling"
    if not cameras or len(set(cameras)) != len(cameras):
        raise CamlidarError("--cameras: name each camera once")
    # The rig places the LiDAR from the first camera; the others follow from the front one's.
    t_front_lidar = invert(mounted_camera(np.eye(4), cameras[0])) @ t_cam_lidar
    mounts = {name: mounted_camera(t_front_lidar, name) for name in cameras}
    extra = list(cameras[1:])
    # Write into a temporary sibling folder and rename at the end: never a half-written drive.
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        (tmp / "images").mkdir()
        (tmp / "scans").mkdir()
        for name in extra:
            (tmp / camera_folder(name)).mkdir()
        if depth:
            (tmp / "depth").mkdir()
        exposure_drift = np.exp(0.08 * np.cumsum(np.random.default_rng([seed, 5]).standard_normal(frames)) * 0.3)
        job = _FrameJob((seed, frames, trajectory, moving, speed, rig, lever_arm), cam, model, settings,
                        exposure_drift, rolling, mounts, cameras, depth)
        bar = None
        if progress and frames > 1:
            bar = Progress(transient=True)
            bar.start()
            task = bar.add_task(f"simulating {frames} frames", total=frames)
        try:
            scene = _render_all(job, tmp, render_workers(frames, workers),
                        None if bar is None else (lambda: bar.advance(task)))
        finally:
            if bar is not None:
                bar.stop()
        pose_lines = [_pose_line(scene.lidar_pose(i)) for i in range(frames)]
        times = [float(scene.trajectory.times[i]) for i in range(frames)]
        time_lines = [f"{t + time_offset:.6f} {t:.6f}" for t in times]
        atomic_write_text(tmp / "poses.txt", f"# {POSES_NOTE}\n" + "\n".join(pose_lines) + "\n")
        atomic_write_text(tmp / "timestamps.txt", "\n".join(time_lines) + "\n")
        if rolling:
            atomic_write_text(tmp / "lidar.yaml", lidar_yaml_text(model.sweep))
        gt = Calibration(cam, scene.T_cam_lidar, extras={
            "simulation": {"seed": int(seed), "frames": int(frames), "trajectory": trajectory, "lidar": model.name,
                           "moving": int(moving), "sweep": sweep,
                           "rig": rig if lever_arm is None else "lever-arm",
                           "lever_arm_m": float(np.linalg.norm(scene.T_cam_lidar[:3, 3])),
                           "speed_mps": round(scene.trajectory.mean_speed, 3),
                           "time_offset_s": float(time_offset), "poses": f"poses.txt: {POSES_NOTE}",
                           "note": "ground truth for evaluation only"}})
        gt.save(tmp / "ground_truth.yaml")
        for cam_name in extra:
            Calibration(cam, mounts[cam_name], extras={**gt.extras, "camera": cam_name,
                                                        "images": camera_folder(cam_name)}
                        ).save(tmp / f"ground_truth_{cam_name}.yaml")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def read_poses(path: str | os.PathLike) -> np.ndarray:
    """poses.txt -> (n,4,4) LiDAR poses in the world."""
    rows = np.loadtxt(path, ndmin=2)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def build_camera(preset: str = "kitti", camera_yaml: str | os.PathLike | None = None,
                 overrides: dict[str, float | None] | None = None) -> Camera:
    """A camera from a preset or the camera section of a calibration.yaml, with single intrinsics overridden.

    ``overrides`` keys: fx, fy, cx, cy, k1, k2, p1, p2, k3, width, height (None: keep).
    """
    if camera_yaml is not None:
        cal = Calibration.load(camera_yaml)
        if cal.camera is None:
            raise CamlidarError(f"{camera_yaml}: has no 'camera' section")
        cam = cal.camera
    else:
        cam = camera_preset(preset)
    ov = {k: v for k, v in (overrides or {}).items() if v is not None}
    if not ov:
        return cam
    p = dict(zip(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"), cam.params.tolist()))
    unknown = set(ov) - set(p) - {"width", "height"}
    if unknown:
        raise CamlidarError(f"unknown camera parameter(s): {', '.join(sorted(unknown))}")
    p.update({k: float(v) for k, v in ov.items() if k in p})
    w = int(ov.get("width", cam.width))
    h = int(ov.get("height", cam.height))
    if w <= 0 or h <= 0 or p["fx"] <= 0 or p["fy"] <= 0:
        raise CamlidarError("camera width, height, fx and fy must be positive")
    return Camera(p["fx"], p["fy"], p["cx"], p["cy"], (p["k1"], p["k2"], p["p1"], p["p2"], p["k3"]), width=w, height=h)
