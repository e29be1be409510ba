"""The simulator: ground-truth consistency, determinism, folder format, presets and the CLI."""

from __future__ import annotations

import hashlib
from types import SimpleNamespace

import numpy as np
import pytest

from camlidar.cli import main
from camlidar.data.calibration import Calibration
from camlidar.data.drive import open_folder
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose, rotvec_to_matrix
from camlidar.sim.cars import mover_triangles
from camlidar.sim.check import depth_consistency
from camlidar.sim.drive import (
    MAX_RENDER_WORKERS,
    build_camera,
    camera_preset,
    default_mounting,
    make_scene,
    read_poses,
    render_frame,
    render_workers,
    simulate_drive,
)
from camlidar.sim.lidar import beam_directions, lidar_preset
from camlidar.sim.raycast import Hits
from camlidar.sim.render import sample_albedo
from camlidar.sim.textures import Material


@pytest.fixture(scope="module")
def drive_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "drive"
    # Instantaneous scans: these tests judge the points as measured at the image's instant (a
    # rolling sweep's raw points are off by the motion; test_rolling_sweep covers those).
    simulate_drive(out, frames=3, seed=5, camera="kitti", lidar="hdl64", trajectory="turns", depth=True,
                   progress=False, sweep="instant")
    return out


def test_folder_format(drive_dir):
    drive = open_folder(drive_dir)
    assert len(drive) == 3
    assert drive.image_size() == (1242, 375)
    img = drive[0].load_image()
    assert img.shape == (375, 1242, 3) and img.dtype == np.uint8
    assert 40 < img.mean() < 200 and img.std() > 20  # exposed, not flat
    scan = drive[0].load_scan()
    assert scan.shape[1] == 4 and 60_000 < len(scan) < 256_000
    assert 0.0 <= scan[:, 3].min() and scan[:, 3].max() <= 1.0
    r = np.linalg.norm(scan[:, :3], axis=1)
    assert r.min() >= 0.9 - 0.1 and r.max() <= 120.0 + 0.2
    assert drive[1].image_time == pytest.approx(0.1) and drive[1].scan_time == pytest.approx(0.1)
    poses = read_poses(drive_dir / "poses.txt")
    assert poses.shape == (3, 4, 4)
    assert np.allclose(poses[:, :3, :3] @ poses[:, :3, :3].transpose(0, 2, 1), np.eye(3), atol=1e-8)
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert np.all((step > 0.2) & (step < 1.5))  # 2-15 m/s at 10 Hz
    assert np.allclose(poses[:, 2, 3], 1.73, atol=0.1)  # LiDAR height above the road
    gt = Calibration.load(drive_dir / "ground_truth.yaml")
    assert gt.camera == camera_preset("kitti")
    assert np.allclose(gt.T_cam_lidar, default_mounting(5)[0], atol=1e-12)
    depth = np.load(drive_dir / "depth" / "000000.npy")
    assert depth.shape == (375, 1242) and depth.dtype == np.float32
    assert 0.5 < (depth > 0).mean() < 1.0  # mostly scene, some sky


def test_ground_truth_consistency(drive_dir):
    """LiDAR points land on pixels of equal depth with the truth; a 0.5°/10 cm error at least doubles misses.

    Per frame, >= 95 % of the points agree within 1 %. The perturbation test pools the frames:
    a 10 cm error along the street is invisible on the road and on facades parallel to it
    (points slide along their own surface), so it shows only at frontal structure and edges.
    """
    gt = Calibration.load(drive_dir / "ground_truth.yaml")
    drive = open_folder(drive_dir)
    wrongs = {}
    for axis in range(3):
        rv = np.zeros(3)
        rv[axis] = np.radians(0.5)
        wrongs[f"rot{axis}"] = make_pose(rotvec_to_matrix(rv), np.zeros(3)) @ gt.T_cam_lidar
        t_tra = gt.T_cam_lidar.copy()
        t_tra[axis, 3] += 0.10
        wrongs[f"tra{axis}"] = t_tra
    base_n = base_bad = 0
    bad = dict.fromkeys(wrongs, 0)
    tot = dict.fromkeys(wrongs, 0)
    for frame in drive:
        depth = np.load(drive_dir / "depth" / f"{frame.index:06d}.npy")
        scan = frame.load_scan()
        base = depth_consistency(scan, depth, gt.camera, gt.T_cam_lidar)
        assert base.n_points > 10_000
        assert base.agree_share >= 0.95, base
        base_n += base.n_points
        base_bad += base.n_points - base.n_agree
        for name, wrong in wrongs.items():
            c = depth_consistency(scan, depth, gt.camera, wrong)
            bad[name] += c.n_points - c.n_agree
            tot[name] += c.n_points
    base_share = base_bad / base_n
    for name in wrongs:
        assert bad[name] / tot[name] >= 2.0 * base_share, (name, bad[name] / tot[name], base_share)


def _digest(folder) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_and_seeds_differ(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for out, seed in ((a, 5), (b, 5), (c, 6)):
        simulate_drive(out, frames=1, seed=seed, camera="pinhole", lidar="vlp32", trajectory="straight",
                       progress=False)
    da, db, dc = _digest(a), _digest(b), _digest(c)
    assert da == db
    assert da["images/000000.png"] != dc["images/000000.png"]
    assert da["scans/000000.bin"] != dc["scans/000000.bin"]


def test_render_workers_write_the_same_bytes(tmp_path):
    # The frames split between this process and two workers (a moving car, so every frame has
    # its own world): the drive is the one a single process writes, byte for byte.
    kw = dict(frames=4, seed=5, camera="pinhole", lidar="vlp32", trajectory="turns", moving=1, progress=False)
    one = simulate_drive(tmp_path / "one", workers=1, **kw)
    three = simulate_drive(tmp_path / "three", workers=3, **kw)
    d1, d3 = _digest(one), _digest(three)
    assert len(d1) == 12 and d1 == d3  # 4 images, 4 scans, poses, timestamps, lidar.yaml, ground truth
    assert render_workers(5) == 1  # too few frames for a second world
    assert 1 <= render_workers(24) <= MAX_RENDER_WORKERS
    with pytest.raises(CamlidarError, match="--workers"):
        render_workers(4, 0)


def test_presets():
    kitti = camera_preset("kitti")
    assert (kitti.width, kitti.height) == (1242, 375) and kitti.is_plausible()
    assert kitti.distortion[0] == pytest.approx(-0.369, abs=0.01)
    wide = camera_preset("wide")
    assert (wide.width, wide.height) == (1920, 1200) and wide.is_plausible() and wide.distortion[0] < -0.25
    assert camera_preset("pinhole").distortion == (0.0,) * 5
    hdl = lidar_preset("hdl64")
    assert hdl.n_beams == 64 and max(hdl.elevations_deg) == pytest.approx(2.0)
    assert min(hdl.elevations_deg) == pytest.approx(-24.8, abs=0.05) and hdl.azimuth_step_deg == pytest.approx(0.09)
    assert lidar_preset("vlp32").n_beams == 32 and lidar_preset("os128").n_beams == 128
    d = beam_directions(hdl)
    assert d.shape == (64 * 4000, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    cam = build_camera("kitti", None, {"fx": 900.0, "k1": -0.3, "width": 1000})
    assert cam.fx == 900.0 and cam.distortion[0] == -0.3 and cam.width == 1000 and cam.fy == kitti.fy
    # The mounting is KITTI-like: camera ~0.27 m in front of the LiDAR, rotation a near axis permutation.
    t_cl, _ = default_mounting(0)
    lidar_in_cam = t_cl[:3, 3]
    assert -0.4 < lidar_in_cam[2] < -0.15 and -0.15 < lidar_in_cam[1] < 0.0
    fwd_cam = t_cl[:3, :3] @ np.array([1.0, 0.0, 0.0])
    assert fwd_cam[2] > np.cos(np.radians(5))


def test_cli(tmp_path):
    out = tmp_path / "cli"
    yaml_path = tmp_path / "cam.yaml"
    Calibration(build_camera("pinhole", None, {"width": 400, "height": 200, "cx": 199.5, "cy": 99.5, "fx": 300.0,
                                               "fy": 300.0, "k1": -0.1}), None).save(yaml_path)
    rc = main(["simulate", str(out), "--frames", "2", "--camera-yaml", str(yaml_path), "--lidar", "os128",
               "--trajectory", "stop-and-go", "--seed", "2", "--no-progress"])
    assert rc == 0
    assert open_folder(out).image_size() == (400, 200)
    assert Calibration.load(out / "ground_truth.yaml").camera.distortion[0] == -0.1
    # Existing output without --force, an unknown preset and an implausible lens: one-line errors (code 2).
    assert main(["simulate", str(out), "--frames", "1", "--no-progress"]) == 2
    assert main(["simulate", str(tmp_path / "x"), "--camera", "fisheye", "--no-progress"]) == 2
    assert main(["simulate", str(tmp_path / "y"), "--trajectory", "loop", "--no-progress"]) == 2
    assert main(["simulate", str(tmp_path / "z"), "--k1", "-0.9", "--no-progress"]) == 2


def test_moving_traffic_is_consistent():
    """Cars in traffic move between frames, are seen by both sensors, and keep the ground truth exact."""
    scene = make_scene(4, 3, "straight", moving=3)
    assert len(scene.movers) == 3
    lead = scene.movers[0]
    a = mover_triangles(scene.world, lead, 0.0).mean(axis=(0, 1))
    b = mover_triangles(scene.world, lead, 0.2).mean(axis=(0, 1))
    ego_step = np.linalg.norm(scene.trajectory.poses[2][:3, 3] - scene.trajectory.poses[0][:3, 3])
    assert np.linalg.norm(b - a) == pytest.approx(ego_step, rel=0.2)  # the lead car keeps its gap
    cam = Camera(300.0, 300.0, 199.5, 74.5, (-0.1, 0.01, 0.0, 0.0, 0.0), width=400, height=150)
    world, caster = scene.at_frame(2)
    assert world.n_faces > scene.world.n_faces
    fr = render_frame(world, scene.lidar_pose(2), cam, lidar_preset("vlp32"), scene.T_cam_lidar, 0, caster=caster)
    static = render_frame(scene.world, scene.lidar_pose(2), cam, lidar_preset("vlp32"), scene.T_cam_lidar, 0,
                          caster=scene.caster)
    # Straight ahead, just below the horizon: the lead car, nearer than the road behind it.
    centre = (slice(83, 90), slice(190, 210))
    assert np.median(fr.depth[centre]) < 30.0 and np.median(fr.depth[centre]) < np.median(static.depth[centre])
    # At this low resolution more points fall on depth edges than at 1242x375, in both worlds:
    # the moving cars must not make the ground truth any less consistent than the static world.
    c = depth_consistency(fr.scan, fr.depth, cam, scene.T_cam_lidar)
    c_static = depth_consistency(static.scan, static.depth, cam, scene.T_cam_lidar)
    assert c.n_points > 1000 and c.agree_share >= 0.85
    assert c.agree_share >= c_static.agree_share - 0.01


@pytest.mark.parametrize("decal", [False, True])
def test_a_texture_stays_put_on_its_surface_at_every_mip_level(decal):
    # Each level's texels must be sampled at their centres: off by half a texel, the texture
    # slid over the surface as the level changed with distance and features drifted.
    size, scale = 256, 2.0
    col = np.sin(2 * np.pi * (np.arange(size) + 0.5) / size)
    tex = np.repeat(np.tile(col[None, :, None], (size, 1, 1)), 3, axis=2).astype(np.float32)
    mat = Material("sine", tex, scale=scale, decal=decal)
    span = 1.0 if decal else scale  # decal UVs run over [0, 1]
    world = SimpleNamespace(uvs=np.array([[[0, 0], [span, 0], [0, span]]], float), material_ids=np.array([0]),
                            materials=[mat])
    u = np.linspace(0.1, 0.4, 7)
    hits = Hits(np.zeros(len(u), np.int64), np.ones(len(u)), u, np.full(len(u), 0.05))
    for level in (0, 2, 4):
        footprint = np.full(len(u), (1.0 if decal else scale) / size * 2.0**level)
        got = sample_albedo(world, hits, np.arange(len(u)), footprint)[:, 0]
        np.testing.assert_allclose(got, np.sin(2 * np.pi * u), atol=0.03, err_msg=f"mip level {level}")
