"""Learned pixel-point correspondences: samples, ground-truth flow, model, training, DDP, inference."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from camlidar.cli import main
from camlidar.data.calibration import Calibration
from camlidar.data.drive import write_scan
from camlidar.errors import InputError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, make_pose, rotvec_to_matrix
from camlidar.matching.checkpoint import load_checkpoint, save_checkpoint
from camlidar.matching.config import TrainConfig
from camlidar.matching.datasets import load_source, source_frames
from camlidar.matching.encoding import fourier_depth, project_scan
from camlidar.matching.infer import WEIGHTS_DIR, load_cascade, predict_correspondences, predict_correspondences_batch
from camlidar.matching.model import FlowNet, ModelConfig, count_parameters, image_edges, lidar_contours, load_widening
from camlidar.matching.samples import (
    Augment,
    Perturbation,
    ground_truth_flow,
    lens_problems,
    make_sample,
    mirror_camera,
    perturb_intrinsics,
    sample_plausible_distortion,
)
from camlidar.matching.train import collate, flow_loss, match_loss, train

TINY = {"widths": [8, 16, 24], "feature_dim": 24, "hidden_dim": 24, "context_dim": 16, "motion_dim": 24,
        "corr_levels": 2, "corr_radius": 2, "iters": 3}
KITTI_CAM = Camera(721.5, 721.5, 609.6, 172.9, width=1242, height=375)


def synthetic_scene(rng: np.random.Generator, cam: Camera, n: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """A textured image and camera-frame points on a ground plane and two walls (not rendered: the
    tests below need consistent geometry, not photo-consistency)."""
    g = rng.uniform([-15, 1.6, 3], [15, 1.6, 40], (n // 2, 3))
    w1 = np.column_stack([np.full(n // 4, -6.0), rng.uniform(-3, 1.6, n // 4), rng.uniform(3, 40, n // 4)])
    w2 = np.column_stack([rng.uniform(-6, 6, n // 4), rng.uniform(-3, 1.6, n // 4), np.full(n // 4, 25.0)])
    pts = np.concatenate([g, w1, w2])
    noise = rng.integers(0, 255, (cam.height // 4 + 1, cam.width // 4 + 1, 3)).astype(np.uint8)
    img = cv2.resize(noise, (cam.width, cam.height), interpolation=cv2.INTER_CUBIC)
    return img, pts


# ---------------------------------------------------------------------------- encoding
def test_zbuffer_keeps_nearest_and_fourier_zero_where_empty():
    cam = Camera(100.0, 100.0, 31.5, 23.5, width=64, height=48)
    pts = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 5.0], [0.001, 0.0, 20.0], [1.0, 0.5, 4.0], [0.0, 0.0, -3.0]])
    proj = project_scan(pts, cam)
    # The three points on the optical axis share pixel (32, 24) (cx 31.5 rounds up); the nearest wins.
    assert proj.index[24, 32] == 1
    assert proj.depth[24, 32] == pytest.approx(5.0)
    assert set(proj.kept.tolist()) == {1, 3}
    f = fourier_depth(proj.depth, 6)
    assert f.shape == (13, 48, 64)
    assert np.count_nonzero(np.abs(f).sum(0)) == 2
    assert f[12, 24, 32] == pytest.approx(5.0 / 160.0)


# ---------------------------------------------------------------------------- lenses
@pytest.mark.parametrize("cam", [KITTI_CAM, Camera(400.0, 400.0, 320.0, 240.0, width=640, height=480),
                                 Camera(1400.0, 1390.0, 960.0, 540.0, width=1920, height=1080)])
def test_distortion_sampler_always_plausible(cam):
    rng = np.random.default_rng(3)
    radial = []
    for _ in range(60):
        lens = cam.with_distortion(sample_plausible_distortion(rng, cam, max_radial=0.25))
        assert lens.is_plausible()
        assert not lens_problems(lens, max_radial=0.30)
        # r_max beyond the farthest corner: the lens is monotonic over the whole image.
        corners = lens.corner_pixels()
        rays = lens.unproject(corners)
        assert np.hypot(rays[:, 0], rays[:, 1]).max() < lens.r_max
        k1, k2, _, _, k3 = lens.distortion
        radial.append(k1)
        pert = perturb_intrinsics(rng, lens, 0.10)
        assert pert.is_plausible()
        assert np.all(np.abs(pert.params[:4] / lens.params[:4] - 1) <= 0.10 + 1e-12)
    # Both barrel and pincushion lenses are drawn, not just the undistorted fallback.
    assert min(radial) < 0 < max(radial)


def test_mirror_camera_flips_pixels():
    cam = Camera(700.0, 690.0, 600.0, 180.0, (-0.2, 0.05, 0.001, -0.002, 0.01), width=1242, height=375)
    pts = np.random.default_rng(0).uniform([-10, -3, 4], [10, 3, 40], (500, 3))
    uv, ok = cam.project(pts)
    uvm, okm = mirror_camera(cam).project(pts * [-1, 1, 1])
    assert np.array_equal(ok, okm)
    np.testing.assert_allclose(uvm[:, 0], cam.width - 1 - uv[:, 0], atol=1e-9)
    np.testing.assert_allclose(uvm[:, 1], uv[:, 1], atol=1e-9)


# ---------------------------------------------------------------------------- ground truth
@pytest.mark.parametrize("remap", [0.0, 1.0])
def test_ground_truth_flow_matches_camera_model(remap):
    """perturbed pixel + flow == true projection of the same 3-D point (checked with OpenCV), and the
    perturbed pixel is the projection with the perturbed (K, D, T)."""
    rng = np.random.default_rng(5)
    cam = KITTI_CAM.with_distortion((-0.15, 0.03, 0.0005, -0.0008, 0.0))
    img, pts = synthetic_scene(rng, cam)
    aug = Augment(remap_prob=remap, mirror_prob=0.5, crop=(512, 256), max_points=2000)
    for _ in range(4):
        s = make_sample(rng, img, pts, cam, Perturbation(5.0, 0.3, 0.05), aug)
        m = s.mask
        assert m.sum() > 200
        meta = s.meta
        p = meta["points_cam"][s.index[m]]
        tc, ec, te = meta["true_camera"], meta["est_camera"], meta["t_err"]
        true_uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), tc.K, tc.D)
        np.testing.assert_allclose(s.uv[m] + s.flow[m], true_uv[:, 0], atol=2e-3)  # float32 storage
        pe = p @ te[:3, :3].T + te[:3, 3]
        est_uv, _ = cv2.projectPoints(pe, np.zeros(3), np.zeros(3), ec.K, ec.D)
        np.testing.assert_allclose(s.uv[m], est_uv[:, 0], atol=2e-3)
        # In float64 (before storage) the identity holds to 1e-6 px.
        uv_e, fl, ok = ground_truth_flow(p, tc, ec, te)
        np.testing.assert_allclose((uv_e + fl)[ok], true_uv[ok, 0], atol=1e-6)
        assert np.all(tc.in_image(s.uv[m] + s.flow[m]))
        if meta["true_camera"].distortion != cam.distortion and remap == 0.0:
            # without remapping the true lens is the frame's own (or its mirror image)
            assert meta["true_camera"].distortion[3] == pytest.approx(-cam.distortion[3])


def test_zero_perturbation_gives_zero_flow():
    rng = np.random.default_rng(1)
    img, pts = synthetic_scene(rng, KITTI_CAM)
    s = make_sample(rng, img, pts, KITTI_CAM, Perturbation(0.0, 0.0, 0.0), Augment(remap_prob=1.0))
    assert s.mask.sum() > 500
    assert np.abs(s.flow[s.mask]).max() < 1e-4


# ---------------------------------------------------------------------------- model and training
def _fixed_batch(rng, n=4, crop=(128, 64), pert=Perturbation(1.0, 0.05, 0.02)):
    cam = Camera(180.0, 180.0, 155.5, 47.5, width=312, height=96)
    img, pts = synthetic_scene(rng, cam, 8000)
    aug = Augment(remap_prob=0.0, mirror_prob=0.0, crop=crop, max_points=400)
    return collate([make_sample(rng, img, pts, cam, pert, aug) for _ in range(n)])


def test_small_model_overfits_a_handful_of_samples():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    batch = _fixed_batch(np.random.default_rng(2))
    model = FlowNet(ModelConfig.from_dict(TINY))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):
        flows, log_b = model(batch["rgb"], batch["lidar"])
        loss, met = flow_loss(flows, log_b, batch, 0.8, 0.0, 400.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    first, last = np.mean(losses[:3]), np.mean(losses[-3:])
    assert last < first / 10.0, (first, last)
    assert met["epe"] < met["init_epe"] / 5.0


def test_full_size_forward_shapes():
    model = FlowNet(ModelConfig())
    assert 2e5 < count_parameters(model) < 2e6
    with torch.no_grad():
        flows, log_b = model(torch.zeros(1, 3, 96, 160), torch.zeros(1, 13, 96, 160), iters=2)
    assert len(flows) == 2 and flows[-1].shape == (1, 2, 12, 20) and log_b.shape == (1, 1, 12, 20)


def write_synthetic_drive(root: Path, n: int = 2) -> Path:
    """A generic-format drive (images/, scans/, ground_truth.yaml) from the synthetic scene."""
    rng = np.random.default_rng(0)
    cam = Camera(180.0, 180.0, 155.5, 47.5, width=312, height=96)
    t_cam_lidar = make_pose(rotvec_to_matrix(np.array([1.2, -1.2, 1.2])), np.array([0.05, -0.1, -0.3]))
    (root / "images").mkdir(parents=True)
    (root / "scans").mkdir()
    for i in range(n):
        img, pts = synthetic_scene(rng, cam, 6000)
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"), img)
        lid = pts @ invert(t_cam_lidar)[:3, :3].T + invert(t_cam_lidar)[:3, 3]
        write_scan(root / "scans" / f"{i:06d}.bin", np.column_stack([lid, np.ones(len(lid))]))
    Calibration(cam, t_cam_lidar).save(root / "ground_truth.yaml")
    return root


def _tiny_config(tmp_path: Path, drive: Path, steps: int) -> Path:
    cfg = {"name": "tiny", "seed": 0, "model": TINY, "steps": steps, "batch_size": 2, "log_every": 1,
           "val_every": 2, "val_samples": 1, "val_crop": [128, 64], "checkpoint_every": 2, "num_workers": 0,
           "perturbation": {"rotation_deg": 1.0, "translation_m": 0.05, "intrinsics_frac": 0.02},
           "augment": {"crop": [128, 64], "max_points": 300},
           "train_sources": [{"type": "folder", "path": str(drive)}],
           "val_sources": [{"type": "folder", "path": str(drive), "frames": "1"}]}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _env() -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(Path(__file__).resolve().parents[2] / "src"))
    return env


def test_train_cli_resume_and_checkpoint_contents(tmp_path):
    drive = write_synthetic_drive(tmp_path / "drive")
    cfg = _tiny_config(tmp_path, drive, steps=4)
    out = tmp_path / "run"
    train(TrainConfig.load(cfg), out, max_steps=2, quiet=True)  # an interrupted run
    assert load_checkpoint(out / "last.pt")["step"] == 2
    assert main(["train", str(cfg), "--out", str(out)]) == 2  # non-empty output, no --resume/--force
    assert main(["train", str(cfg), "--out", str(out), "--resume", str(out / "last.pt")]) == 0
    ck = load_checkpoint(out / "last.pt")
    assert ck["step"] == 4
    assert ck["perturbation"]["rotation_deg"] == 1.0
    assert ck["provenance"]["seed"] == 0 and ck["provenance"]["steps"] == 4
    assert ck["model_config"]["hidden_dim"] == 24
    rows = (out / "train.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 and rows[0].startswith("step,")
    assert (out / "val.csv").is_file() and (out / "curves.png").stat().st_size > 1000


def test_two_process_gloo_ddp_run(tmp_path):
    drive = write_synthetic_drive(tmp_path / "drive")
    cfg = _tiny_config(tmp_path, drive, steps=3)
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "camlidar.cli", "train", str(cfg), "--out", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=_env())
    assert res.returncode == 0, res.stderr[-3000:]
    ck = load_checkpoint(out / "last.pt")
    assert ck["step"] == 3
    assert len((out / "train.csv").read_text().splitlines()) == 1 + 3


# ---------------------------------------------------------------------------- inference
def test_inference_api_shapes_ranges_and_batching(tmp_path):
    torch.manual_seed(0)
    drive = write_synthetic_drive(tmp_path / "drive", n=1)
    calib = Calibration.load(drive / "ground_truth.yaml")
    img = cv2.cvtColor(cv2.imread(str(drive / "images" / "000000.png")), cv2.COLOR_BGR2RGB)
    scan = np.fromfile(drive / "scans" / "000000.bin", np.float32).reshape(-1, 4)
    model = FlowNet(ModelConfig.from_dict(TINY))
    cfg = TrainConfig(name="t", stage=2, model=model.cfg)
    save_checkpoint(tmp_path / "w" / "stage2.pt", model, cfg, 0, {})
    stages = load_cascade([tmp_path / "w" / "stage2.pt"])
    assert stages[0].stage == 2 and stages[0].perturbation["rotation_deg"] == cfg.perturbation.rotation_deg
    pts, pix, conf = predict_correspondences(stages[0], img, scan, calib)
    assert pts.shape[1] == 3 and pix.shape == (len(pts), 2) and conf.shape == (len(pts),)
    assert len(pts) > 300
    assert np.all(calib.camera.in_image(pix))
    assert np.all((conf > 0) & (conf <= 1))
    # every returned point is a row of the input scan
    rows = {tuple(r) for r in np.round(scan[:, :3].astype(np.float64), 5)}
    assert all(tuple(r) in rows for r in np.round(pts[:50], 5))
    batch = predict_correspondences_batch(stages[0], [img, img], [scan, scan], [calib, calib])
    for p2, x2, c2 in batch:
        np.testing.assert_allclose(p2, pts)
        np.testing.assert_allclose(x2, pix, atol=1e-3)
        np.testing.assert_allclose(c2, conf, atol=1e-4)


def test_shipped_weights_load_if_present():
    if not list(WEIGHTS_DIR.glob("stage*.pt")):
        pytest.skip("no shipped weights yet")
    stages = load_cascade()
    ranges = [s.perturbation["rotation_deg"] for s in stages]
    assert ranges == sorted(ranges, reverse=True)  # coarse to fine
    total = sum(s.path.stat().st_size for s in stages)
    assert total < 30e6


# ---------------------------------------------------------------------------- real data
def test_kitti_raw_source_and_samples(kitti_day):
    """The KITTI loader caches frames with their ground truth; samples from them carry exact flows."""
    drive = kitti_day / "2011_09_26_drive_0000_sync"
    frames = load_source({"type": "kitti_raw", "path": str(drive), "camera": "image_02", "frames": "3"})
    assert len(frames) == 1 and frames[0].name.endswith("0000000003")
    f = frames[0]
    assert f.image.shape == (375, 1242, 3)
    assert f.camera.fx == pytest.approx(721.5377) and f.camera.cx == pytest.approx(609.5593)
    # The frustum cut keeps the points in front of the camera: a 64-beam scan gives >10k of them.
    assert len(f.points_cam) > 10000 and f.points_cam[:, 2].min() > 0.5
    uv, ok = f.camera.project(f.points_cam.astype(np.float64), in_image=True)
    assert ok.sum() > 10000
    s = make_sample(np.random.default_rng(0), f.image, f.points_cam, f.camera, Perturbation(2.0, 0.2, 0.03),
                    Augment(remap_prob=1.0))
    m = s.mask
    assert m.sum() > 1000
    tc = s.meta["true_camera"]
    true_uv, _ = tc.project(s.meta["points_cam"][s.index[m]])
    np.testing.assert_allclose(s.uv[m] + s.flow[m], true_uv, atol=2e-3)


def test_kitti_odometry_layout_loader(tmp_path):
    """A KITTI odometry sequence (image_2/, velodyne/, calib.txt with P2 and Tr) loads with its ground truth."""
    drive = write_synthetic_drive(tmp_path / "drive", n=1)
    gt = Calibration.load(drive / "ground_truth.yaml")
    seq = tmp_path / "sequences" / "05"
    (seq / "image_2").mkdir(parents=True)
    (seq / "velodyne").mkdir()
    (drive / "images" / "000000.png").rename(seq / "image_2" / "000000.png")
    (drive / "scans" / "000000.bin").rename(seq / "velodyne" / "000000.bin")
    cam = gt.camera
    # Camera 2 of the odometry layout is offset from camera 0 by t_b = K^-1 P2[:, 3].
    t_b = np.array([0.06, 0.0, 0.0])
    p2 = np.column_stack([cam.K, cam.K @ t_b])
    tr = invert(make_pose(np.eye(3), t_b)) @ gt.T_cam_lidar
    (seq / "calib.txt").write_text(
        "P0: " + " ".join(f"{v:.12e}" for v in np.column_stack([cam.K, np.zeros(3)]).ravel()) + "\n"
        + "P2: " + " ".join(f"{v:.12e}" for v in p2.ravel()) + "\n"
        + "Tr: " + " ".join(f"{v:.12e}" for v in tr[:3].ravel()) + "\n")
    frames = load_source({"type": "kitti_odometry", "path": str(seq), "camera": 2})
    assert len(frames) == 1
    f = frames[0]
    assert f.camera.fx == pytest.approx(cam.fx) and f.camera.width == cam.width
    scan = np.fromfile(seq / "velodyne" / "000000.bin", np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    expect = scan @ gt.T_cam_lidar[:3, :3].T + gt.T_cam_lidar[:3, 3]
    # the cached points are the scan in camera 2, cut to the frustum: each is one of the expected points
    d = np.abs(expect[:, None, :] - f.points_cam[None, :20].astype(np.float64)).max(axis=2).min(axis=0)
    assert d.max() < 1e-4


def test_source_frames_use_the_one_frame_syntax():
    """Training sources select frames as every command does: 'a:b' excludes b (camlidar.frames)."""
    assert source_frames({"frames": "0:4"}, 10) == [0, 1, 2, 3]
    assert source_frames({"frames": "40:50"}, 45) == [40, 41, 42, 43, 44]  # cut to the drive
    assert source_frames({"frames": "1,5,7", "every": 2}, 10) == [1, 7]
    assert source_frames({"frames": [2, 3]}, 10) == [2, 3] and source_frames({"frames": 3}, 10) == [3]
    assert source_frames({}, 3) == [0, 1, 2]
    with pytest.raises(InputError, match="old inclusive 'a-b' is now 'a:b\\+1'"):
        source_frames({"path": "drive", "frames": "0-39"}, 50)


def test_match_loss_rewards_a_volume_peaked_at_the_true_cell():
    b, hh, ww = 1, 4, 6
    uv = torch.tensor([[[9.0, 3.0], [20.0, 17.0]]])  # cells (1, 0) and (2, 2)
    flow = torch.tensor([[[8.0, 8.0], [-16.0, 0.0]]])  # true cells (2, 1) and (0, 2)
    batch = {"uv": uv, "flow": flow, "mask": torch.tensor([[True, True]])}
    flat = torch.zeros(b * hh * ww, 1, hh, ww)
    assert abs(float(match_loss(flat, batch)) - math.log(hh * ww)) < 1e-5
    peaked = flat.clone()
    peaked[0 * ww + 1, 0, 1, 2] = 20.0
    peaked[2 * ww + 2, 0, 2, 0] = 20.0
    wrong = flat.clone()
    wrong[0 * ww + 1, 0, 3, 5] = 20.0
    wrong[2 * ww + 2, 0, 0, 0] = 20.0
    assert float(match_loss(peaked, batch)) < 1e-6
    assert float(match_loss(wrong, batch)) > math.log(hh * ww)


def test_edge_channels_mark_depth_jumps_and_widening_keeps_the_old_network():
    depth = torch.zeros(1, 1, 20, 20)
    depth[0, 0, ::2, :10] = 5.0  # a near surface on the left
    depth[0, 0, ::2, 10:] = 20.0  # a far one on the right
    c = lidar_contours(depth)
    fg, bg = c[0, 0], c[0, 1]
    assert fg[:, 6:10].sum() > 0 and fg[:, :5].sum() == 0 and fg[:, 10:].sum() == 0  # near side of the jump
    assert bg[:, 10:14].sum() > 0 and bg[:, 15:].sum() == 0 and bg[:, :10].sum() == 0  # far side
    assert c[0, :, 1::2].sum() == 0  # empty pixels are never contours
    rgb = torch.zeros(1, 3, 16, 16)
    rgb[..., 8:] = 2.0
    e = image_edges(rgb)[0, 0]
    assert e[:, 7:9].min() > 0.5 and e[:, 2:5].max() < 0.05

    torch.manual_seed(0)
    old = FlowNet(ModelConfig.from_dict(TINY)).eval()
    new = FlowNet(ModelConfig.from_dict({**TINY, "edge_channels": True})).eval()
    widened = load_widening(new, old.state_dict())
    assert sorted(widened) == ["lidar_enc.stem.0.weight", "rgb_enc.stem.0.weight"]
    batch = _fixed_batch(np.random.default_rng(3))
    with torch.no_grad():
        a = old(batch["rgb"], batch["lidar"])[0][-1]
        b = new(batch["rgb"], batch["lidar"])[0][-1]
    assert torch.allclose(a, b, atol=1e-5)
