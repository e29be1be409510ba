"""Do simulated drives support SfM and LiDAR odometry? pycolmap on images, KISS-ICP on scans.

Usage: .venv/bin/python benchmarks/sim_sfm_kiss.py [--sfm-frames 15] [--kiss-frames 50] [--seed 0]
                                                  [--skip-sfm] [--skip-kiss] [--out DIR]

1. Simulates a ``turns`` drive of 15 frames (kitti preset) with ``camlidar simulate``'s API
   and runs plain pycolmap on its images: OPENCV model, one camera, principal point refined,
   COLMAP's forward-motion limits relaxed (reference.md §5). Reports registered frames,
   re-projection error and the focal length against the ground truth (target: within 2 %).
2. Simulates the LiDAR scans of a 50-frame drive per trajectory kind and tracks them with
   KISS-ICP; reports the drift: end-point translation error / distance travelled, and the
   mean relative translation error per frame (target: < 2 %).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.geometry.transforms import invert
from camlidar.init.colmap_io import bundle_adjustment, colmap_log_level
from camlidar.sim.drive import make_scene, simulate_drive
from camlidar.sim.lidar import lidar_preset, simulate_scan


def _set_start(db: Path, model: str, factor: float, w: int, h: int) -> None:
    import pycolmap

    dbh = pycolmap.Database.open(str(db))
    for cam in dbh.read_all_cameras():
        p = np.array(cam.params, dtype=np.float64)
        nf = 2 if model.startswith("OPENCV") else 1
        p[:nf] = factor * max(w, h)
        p[nf:nf + 2] = [w / 2 - 0.5, h / 2 - 0.5]
        p[nf + 2:] = 0.0
        cam.params = p
        cam.has_prior_focal_length = True
        dbh.update_camera(cam)
    dbh.close()


def _summary(rec, model: str, gt, strategy: str, factor: float, t_map: float) -> dict:
    cam = next(iter(rec.cameras.values()))
    p = [float(v) for v in cam.params]
    fx, fy = (p[0], p[1]) if model.startswith("OPENCV") else (p[0], p[0])
    cx, cy = (p[2], p[3]) if model.startswith("OPENCV") else (p[1], p[2])
    return dict(model=model, strategy=strategy, start=factor, registered=rec.num_reg_images(),
                reproj_px=rec.compute_mean_reprojection_error(), fx=fx, fy=fy, cx=cx, cy=cy,
                fx_err=abs(fx / gt.fx - 1), fy_err=abs(fy / gt.fy - 1), params=p, mapping_s=t_map)


def run_sfm(drive_dir: Path, work: Path, threads: int = 2, models=("RADIAL", "OPENCV")) -> dict:
    """Plain pycolmap, two strategies per camera model and starting focal length.

    "colmap": COLMAP's incremental mapper refining the intrinsics as it goes (its default).
    "fixed+staged": map with the intrinsics held at the start, then free focal length,
    distortion and principal point in global bundle adjustments (what camlidar's initializer
    does on weak driving geometry). The selection uses only registration and re-projection
    error, never the ground truth.
    """
    import pycolmap  # deferred, as kiss_icp below: ~1.5 s to import, and --skip-sfm / --skip-kiss leave one out

    colmap_log_level(verbose=False)
    gt = Calibration.load(drive_dir / "ground_truth.yaml").camera
    img_dir = drive_dir / "images"
    n_img = len(list(img_dir.iterdir()))
    w, h = gt.width, gt.height
    runs, t_feat = [], {}
    for model in models:
        db = work / f"{model}.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = model
        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads = threads
        ext.use_gpu = False
        t0 = time.perf_counter()
        pycolmap.extract_features(db, img_dir, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=ext, device=pycolmap.Device.cpu)
        match = pycolmap.FeatureMatchingOptions()
        match.num_threads = threads
        match.use_gpu = False
        pycolmap.match_exhaustive(db, matching_options=match, device=pycolmap.Device.cpu)
        t_feat[model] = time.perf_counter() - t0
        # COLMAP's default start is f = 1.2 x the longer side; KITTI's lens is ~0.77 x. Both
        # starts are blind guesses, not the ground truth.
        for factor in (1.2, 0.6):
            for strategy in ("colmap", "fixed+staged"):
                _set_start(db, model, factor, w, h)
                opts = pycolmap.IncrementalPipelineOptions()
                refine = strategy == "colmap"
                opts.ba_refine_focal_length = refine
                opts.ba_refine_principal_point = refine
                opts.ba_refine_extra_params = refine
                opts.num_threads = threads
                opts.random_seed = 0
                opts.multiple_models = False
                opts.mapper.init_max_forward_motion = 1.0
                opts.mapper.init_min_tri_angle = 4.0
                out = work / f"{model}_{factor}_{strategy}"
                out.mkdir()
                t1 = time.perf_counter()
                recs = pycolmap.incremental_mapping(db, img_dir, out, opts)
                if not recs:
                    continue
                rec = max(recs.values(), key=lambda r: r.num_reg_images())
                if not refine:
                    for stage in ((True, False, False), (True, False, True), (True, True, True)):
                        ba = pycolmap.BundleAdjustmentOptions()
                        ba.refine_focal_length, ba.refine_principal_point, ba.refine_extra_params = stage
                        ba.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
                        ba.print_summary = False
                        bundle_adjustment(rec, ba)  # quiet: pycolmap's own resets COLMAP's log to INFO
                runs.append(_summary(rec, model, gt, strategy, factor, time.perf_counter() - t1))
    best = max(runs, key=lambda r: (r["registered"], -r["reproj_px"])) if runs else None
    return dict(gt=dict(fx=gt.fx, fy=gt.fy, cx=gt.cx, cy=gt.cy, k=list(gt.distortion)), runs=runs, best=best,
                images=n_img, features_s=t_feat)


def run_kiss(kind: str, frames: int, seed: int, lidar: str = "hdl64", voxel: float | None = None) -> dict:
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    scene = make_scene(seed, frames, kind)
    model = lidar_preset(lidar)
    cfg = load_config(None)
    cfg.data.max_range = model.max_range
    cfg.data.deskew = False  # simulated scans are instantaneous
    if voxel is not None:
        cfg.mapping.voxel_size = voxel
    odo = KissICP(cfg)
    est, gt = [], []
    t_sim = t_icp = 0.0
    for i in range(frames):
        t0 = time.perf_counter()
        scan = simulate_scan(scene.world, scene.caster, scene.lidar_pose(i), model, np.random.default_rng([seed, 9, i]))
        t1 = time.perf_counter()
        odo.register_frame(scan[:, :3].astype(np.float64), np.zeros(len(scan)))
        t_icp += time.perf_counter() - t1
        t_sim += t1 - t0
        est.append(np.array(odo.last_pose))
        gt.append(scene.lidar_pose(i))
    gt0 = invert(gt[0])
    gt_rel = np.array([gt0 @ g for g in gt])
    est = np.array(est)
    dist = np.sum(np.linalg.norm(np.diff(gt_rel[:, :3, 3], axis=0), axis=1))
    end_err = np.linalg.norm(est[-1, :3, 3] - gt_rel[-1, :3, 3])
    rel = []
    for i in range(frames - 1):
        d_gt = invert(gt_rel[i]) @ gt_rel[i + 1]
        d_est = invert(est[i]) @ est[i + 1]
        step = np.linalg.norm(d_gt[:3, 3])
        if step > 0.05:
            rel.append(np.linalg.norm((invert(d_gt) @ d_est)[:3, 3]) / step)
    yaw = np.degrees(np.arctan2(gt_rel[-1, 1, 0], gt_rel[-1, 0, 0]))
    return dict(kind=kind, frames=frames, distance_m=float(dist), end_error_m=float(end_err),
                drift_pct=float(100 * end_err / max(dist, 1e-9)),
                mean_rel_pct=float(100 * np.mean(rel)) if rel else 0.0,
                median_rel_pct=float(100 * np.median(rel)) if rel else 0.0,
                yaw_total_deg=float(yaw), sim_s=t_sim, icp_s=t_icp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sfm-frames", type=int, default=15)
    ap.add_argument("--kiss-frames", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", nargs="+", default=["turns", "straight"])
    ap.add_argument("--voxel", type=float, nargs="+", default=[None],
                    help="KISS-ICP voxel sizes to try (default: KISS-ICP's own default)")
    ap.add_argument("--skip-sfm", action="store_true")
    ap.add_argument("--skip-kiss", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="keep the simulated SfM drive here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="sim_sfm_") as tmp:
        tmp = Path(tmp)
        if not args.skip_sfm:
            drive_dir = args.out or tmp / "drive"
            t0 = time.perf_counter()
            simulate_drive(drive_dir, frames=args.sfm_frames, seed=args.seed, trajectory="turns", force=True)
            print(f"simulated {args.sfm_frames} frames in {time.perf_counter() - t0:.1f} s -> {drive_dir}")
            (tmp / "colmap").mkdir()
            r = run_sfm(drive_dir, tmp / "colmap")
            g = r["gt"]
            print(f"ground truth: fx={g['fx']:.2f} fy={g['fy']:.2f} cx={g['cx']:.2f} cy={g['cy']:.2f} k={g['k']}")
            print(f"features + exhaustive matching: {r['features_s']}")
            for run in r["runs"]:
                print(f"pycolmap {run['model']:<7}{run['strategy']:<13} start f={run['start']}x: registered "
                      f"{run['registered']}/{r['images']}, reprojection {run['reproj_px']:.3f} px, "
                      f"fx={run['fx']:.2f} ({100 * run['fx_err']:.2f} %), fy={run['fy']:.2f} "
                      f"({100 * run['fy_err']:.2f} %), cx={run['cx']:.1f}, cy={run['cy']:.1f}, "
                      f"params={np.round(run['params'], 4).tolist()}, mapping {run['mapping_s']:.0f} s")
            if r["best"] is None:
                print("pycolmap built no model")
            else:
                b = r["best"]
                print(f"selected (most registered, then lowest reprojection): {b['model']} {b['strategy']} "
                      f"start {b['start']}x: {b['registered']}/{r['images']} registered, fx {100 * b['fx_err']:.2f} %, "
                      f"fy {100 * b['fy_err']:.2f} % from the ground truth")
        if not args.skip_kiss:
            for voxel, kind in [(vx, kd) for vx in args.voxel for kd in args.kinds]:
                k = run_kiss(kind, args.kiss_frames, args.seed, voxel=voxel)
                print(f"KISS-ICP voxel={voxel or 'default'} {kind:<12} {k['frames']} frames, {k['distance_m']:.1f} m, "
                      f"yaw {k['yaw_total_deg']:.0f} deg: end-point drift {k['drift_pct']:.2f} % "
                      f"({k['end_error_m']:.3f} m); frame-to-frame translation error mean {k['mean_rel_pct']:.2f} %, "
                      f"median {k['median_rel_pct']:.2f} %; scans {k['sim_s']:.0f} s, ICP {k['icp_s']:.0f} s")


if __name__ == "__main__":
    main()
