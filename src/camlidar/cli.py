"""The ``camlidar`` command line: a thin typer layer over the Python API.

Each command parses its options and calls one function of the package; heavy modules
are imported inside the commands so that ``camlidar --help`` stays fast. Errors the user
can cause (:class:`~camlidar.errors.CamlidarError`) print one line and exit with code 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from camlidar.errors import CamlidarError

app = typer.Typer(
    name="camlidar",
    help="Target-less joint intrinsic and extrinsic camera-LiDAR calibration.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
evaluate_app = typer.Typer(help="Measure accuracy against ground truth.", no_args_is_help=True)
app.add_typer(evaluate_app, name="evaluate")


@app.command()
def inspect(
    calibration: Path = typer.Argument(..., help="A calibration.yaml file."),
) -> None:
    """Check a calibration.yaml: parse it, report the lens's valid radius and plausibility."""
    from camlidar.data.calibration import Calibration

    calib = Calibration.load(calibration)
    if calib.camera is not None:
        cam = calib.camera
        typer.echo(f"camera {cam.width}x{cam.height}: fx={cam.fx:.3f} fy={cam.fy:.3f} cx={cam.cx:.3f} cy={cam.cy:.3f}")
        typer.echo(f"  distortion [k1 k2 p1 p2 k3] = {list(cam.distortion)}")
        typer.echo(f"  r_max = {cam.r_max:.4f}")
        problems = cam.plausibility()
        typer.echo("  lens: plausible" if not problems else "  lens: " + "; ".join(problems))
    if calib.T_cam_lidar is not None:
        from camlidar.geometry.transforms import matrix_to_rotvec

        rv = matrix_to_rotvec(calib.T_cam_lidar[:3, :3])
        typer.echo(f"lidar_to_camera: rotation {float(sum(rv**2) ** 0.5) * 57.29577951308232:.3f} deg, "
                   f"translation {[round(float(v), 4) for v in calib.T_cam_lidar[:3, 3]]} m")


@app.command()
def initialize(
    dataset: Path = typer.Argument(..., help="A drive: generic folder (images/ + scans/) or a KITTI raw drive."),
    out: Path = typer.Option(..., "--out", help="Output folder for initial.yaml and initialize.json."),
    frames: int = typer.Option(20, "--frames", min=3, help="Number of frames N_init for SfM and hand-eye."),
    camera_guess: Path = typer.Option(None, "--camera", help="Optional calibration.yaml whose camera seeds SfM."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
) -> None:
    """Target-less initialization: intrinsics by SfM, extrinsic by aligning camera and LiDAR motion."""
    from camlidar.data.calibration import Calibration
    from camlidar.data.drive import open_dataset
    from camlidar.errors import CamlidarError as _Err
    from camlidar.init.initialize import initialize as run_init
    from camlidar.init.initialize import write_outputs

    for name in ("initial.yaml", "initialize.json"):
        if (out / name).exists() and not force:
            raise _Err(f"{out / name}: exists already (use --force to overwrite)")
    drive = open_dataset(dataset)
    cam = Calibration.load(camera_guess).camera if camera_guess is not None else None
    result = run_init(drive, n_init=frames, progress=True, camera=cam)
    yaml_p, json_p = write_outputs(result, out, force=True)
    c = result.calibration.camera
    typer.echo(f"camera: fx={c.fx:.2f} fy={c.fy:.2f} cx={c.cx:.2f} cy={c.cy:.2f} "
               f"(SfM registered {result.report['sfm']['registered']}/{result.report['sfm']['input_frames']}, "
               f"{result.report['sfm']['mean_reprojection_px']:.2f} px)")
    t = result.calibration.T_cam_lidar
    typer.echo(f"extrinsic: translation {[round(float(v), 3) for v in t[:3, 3]]} m")
    for w in result.warnings:
        typer.echo(f"warning: {w}")
    typer.echo(f"wrote {yaml_p} and {json_p}")


@app.command("train")
def train_cmd(
    config: Path = typer.Argument(..., help="Training config YAML (see configs/stage1.yaml)."),
    out: Path = typer.Option(..., "--out", help="Output folder: checkpoints, train.csv, val.csv, curves.png."),
    resume: Path | None = typer.Option(None, "--resume", help="Continue from a last.pt checkpoint."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    force: bool = typer.Option(False, "--force", help="Write into a non-empty output folder."),
    steps: int | None = typer.Option(None, "--steps", help="Override the config's number of steps."),
) -> None:
    """Train one cascade stage of the correspondence network (also under torchrun for DDP)."""
    from camlidar.matching.config import TrainConfig
    from camlidar.matching.train import train

    if device not in ("cpu", "cuda"):
        raise CamlidarError(f"--device must be cpu or cuda, got '{device}'")
    cfg = TrainConfig.load(config)
    if steps is not None:
        cfg.steps = steps
    result = train(cfg, out, resume=resume, device=device, force=force)
    typer.echo(f"trained {result['step']} steps; best validation EPE {result['best_val']:.3f} px; "
               f"checkpoints in {out}")


@app.command()
def simulate(
    out: Path = typer.Argument(..., help="Output folder for the simulated drive."),
    frames: int = typer.Option(20, "--frames", min=1, help="Number of frames (10 Hz)."),
    seed: int = typer.Option(0, "--seed", help="World, rig and trajectory seed: same seed, same bytes."),
    camera: str = typer.Option("kitti", "--camera", help="Camera preset: kitti, wide or pinhole."),
    camera_yaml: Path | None = typer.Option(None, "--camera-yaml", help="calibration.yaml whose camera is used."),
    lidar: str = typer.Option("hdl64", "--lidar", help="LiDAR preset: hdl64, vlp32 or os128."),
    trajectory: str = typer.Option("turns", "--trajectory",
                                   help="straight, turns, scurve, stop-and-go or random."),
    depth: bool = typer.Option(False, "--depth", help="Also write depth/NNNNNN.npy (camera Z per pixel)."),
    moving: int = typer.Option(0, "--moving", min=0, help="Cars in traffic: one ahead in the lane, the rest oncoming."),
    fx: float | None = typer.Option(None, "--fx"),
    fy: float | None = typer.Option(None, "--fy"),
    cx: float | None = typer.Option(None, "--cx"),
    cy: float | None = typer.Option(None, "--cy"),
    k1: float | None = typer.Option(None, "--k1"),
    k2: float | None = typer.Option(None, "--k2"),
    p1: float | None = typer.Option(None, "--p1"),
    p2: float | None = typer.Option(None, "--p2"),
    k3: float | None = typer.Option(None, "--k3"),
    width: int | None = typer.Option(None, "--width"),
    height: int | None = typer.Option(None, "--height"),
    force: bool = typer.Option(False, "--force", help="Replace an existing output folder."),
    progress: bool = typer.Option(True, "--progress/--no-progress"),
) -> None:
    """Simulate a drive with exact ground truth (ground_truth.yaml, poses.txt; optional depth)."""
    from camlidar.sim.drive import build_camera, simulate_drive

    cam = build_camera(camera, camera_yaml, dict(fx=fx, fy=fy, cx=cx, cy=cy, k1=k1, k2=k2, p1=p1, p2=p2, k3=k3,
                                                 width=width, height=height))
    path = simulate_drive(out, frames=frames, seed=seed, camera=cam, lidar=lidar, trajectory=trajectory,
                          depth=depth, progress=progress, force=force, moving=moving)
    typer.echo(f"wrote {frames} frames to {path} (ground truth: {path / 'ground_truth.yaml'})")


@app.command()
def convert(
    calibration: str = typer.Argument(
        ..., help="A calibration.yaml, or a ground-truth spec such as kitti:DAY_DIR:image_02[:raw]."
    ),
    to: str = typer.Option(..., "--to", help="Output format: opencv | ros | kitti."),
    out: Path = typer.Option(..., "--out", help="Output file (opencv, ros) or folder (kitti)."),
    camera: str = typer.Option("image_02", help="Camera name written (ROS camera_name; KITTI camera slot)."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing files."),
) -> None:
    """Write a calibration in OpenCV, ROS camera_info or KITTI raw format."""
    from camlidar.data.formats import export_calibration
    from camlidar.data.kitti import load_ground_truth

    calib = load_ground_truth(calibration)
    for path in export_calibration(calib, to, out, force=force, camera=camera):
        typer.echo(f"wrote {path}")


@app.command("joint-solve")
def joint_solve_cmd(
    correspondences: Path = typer.Argument(
        ..., help="Correspondences: .npz (points, pixels[, weights]) or text lines 'x y z u v [w]'."
    ),
    init: Path = typer.Argument(..., help="Initial calibration.yaml (camera and lidar_to_camera)."),
    out: Path = typer.Option(..., "--out", help="Output calibration.yaml."),
    free: str = typer.Option("all", "--free", help="all | extrinsics | intrinsics | comma list (fx,cx,rotation,...)."),
    loss_scale: float = typer.Option(2.0, "--loss-scale", help="Cauchy scale in pixels."),
    pp_prior: float = typer.Option(
        None, "--pp-prior", help="σ of the principal-point prior in px (default 10 % of the image width)."
    ),
    no_pp_prior: bool = typer.Option(False, "--no-pp-prior", help="No principal-point prior (the paper's 'no ppp')."),
    max_iterations: int = typer.Option(100, "--max-iterations", min=1),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output."),
) -> None:
    """Jointly refine intrinsics and extrinsics from pixel-point correspondences (robust, Cauchy)."""
    import math

    from camlidar.data.calibration import Calibration
    from camlidar.errors import InputError
    from camlidar.optimize.correspondence_file import load_correspondences
    from camlidar.optimize.joint import joint_optimize

    if out.exists() and not force:
        raise InputError(out, "exists already (use --force to overwrite)")
    points, pixels, weights = load_correspondences(correspondences)
    calib = Calibration.load(init).require_complete(str(init))
    free_arg = free if "," not in free else [f.strip() for f in free.split(",") if f.strip()]
    prior = None if no_pp_prior else ("auto" if pp_prior is None else pp_prior)
    res = joint_optimize(
        points, pixels, calib, weights=weights, free=free_arg, loss_scale_px=loss_scale,
        pp_prior_sigma_px=prior, max_iterations=max_iterations,
    )
    typer.echo(res.report())
    result = res.calibration
    result.extras["joint_solve"] = {
        "std": {k: v for k, v in res.std_human().items() if k in res.free},
        "sigma_px": float(res.summary.sigma_px) if math.isfinite(res.summary.sigma_px) else None,
        "inliers": int(res.inliers.sum()),
        "used": int(res.used.sum()),
        "correspondences": int(len(res.used)),
        "iterations": res.summary.iterations,
        "termination": res.summary.termination,
        "warnings": list(res.observability["warnings"]),
    }
    result.save(out)
    typer.echo(f"wrote {out}")


@app.command()
def calibrate(
    dataset: Path = typer.Argument(..., help="A drive: generic folder or KITTI raw *_sync folder."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for the results."),
    init: Path | None = typer.Option(None, "--init", help="calibration.yaml: its sections replace the init."),
    camera: str = typer.Option("image_02", "--camera", help="KITTI raw camera folder."),
    frames: str | None = typer.Option(None, "--frames", help="Frames to refine on: 'a:b[:step]' or 'i,j,k'."),
    n_frames: int = typer.Option(12, "--n-frames", help="Frames spread over the drive when --frames is not given."),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    no_pp_prior: bool = typer.Option(False, "--no-pp-prior", help="No prior on the principal point (ablation)."),
    iterations: int = typer.Option(11, "--iterations", help="Total refinement iterations (N_total)."),
    intrinsic_iterations: int = typer.Option(5, "--intrinsic-iterations", help="Iterations with free intrinsics."),
    weights: Path | None = typer.Option(None, "--weights", help="Folder of cascade checkpoints (stage*.pt)."),
    matcher: str = typer.Option("network", "--matcher",
                                help="Correspondences: 'network' (learned cascade) or 'edges' (LiDAR contours "
                                     "matched to image edges, no weights)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an earlier result in --out."),
) -> None:
    """Calibrate camera intrinsics and LiDAR-to-camera extrinsics jointly, with no target and no guess."""
    from camlidar.data.calibration import Calibration
    from camlidar.pipeline import CalibrateConfig, RefineConfig, parse_frames
    from camlidar.pipeline import calibrate as run_calibrate

    init_calib = Calibration.load(init) if init is not None else None
    cfg = CalibrateConfig(n_frames=n_frames, device=device, matcher=matcher,
                          refine=RefineConfig(n_total=iterations, n_intr=intrinsic_iterations))
    res = run_calibrate(
        dataset, out, init=init_calib, camera=camera, frames=parse_frames(frames), seed=seed, device=device,
        pp_prior=not no_pp_prior, force=force, config=cfg, weights=weights,
        command="camlidar " + " ".join(sys.argv[1:]),
    )
    _print_result(res)


def _print_result(res, errors: dict | None = None) -> None:
    from camlidar.pipeline import summary_table

    typer.echo(summary_table(res.calibration, res.refine.std, errors))
    for w in res.warnings:
        typer.echo(f"warning: {w}")
    typer.echo(f"report: {res.out_dir / 'report.html'}")


@app.command()
def demo(
    out: Path | None = typer.Option(None, "--out", "-o", help="Folder for the demo (default: ./camlidar-demo)."),
    frames: int = typer.Option(24, "--frames", help="Frames to simulate."),
    seed: int = typer.Option(0, "--seed"),
    force: bool = typer.Option(False, "--force", help="Overwrite an earlier demo in --out."),
) -> None:
    """Simulate a drive (the embedded default), calibrate it with no initial guess, compare with the truth."""
    from camlidar.pipeline import run_demo

    res, errors = run_demo(out, frames=frames, seed=seed, force=force)
    _print_result(res, errors)


@evaluate_app.command("matches")
def evaluate_matches_cmd(
    dataset: Path = typer.Argument(..., help="A drive: generic folder or KITTI raw *_sync folder."),
    ground_truth: str = typer.Option(..., "--ground-truth", help="calibration.yaml or kitti:DAY_DIR:image_02."),
    stage: str = typer.Option("all", "--stage", help="Cascade stage number, or 'all'."),
    rot_noise: float | None = typer.Option(None, "--rot-noise", help="Rotation noise per axis, degrees "
                                           "(default: each stage's training range)."),
    trans_noise: float | None = typer.Option(None, "--trans-noise", help="Translation noise per axis, metres."),
    intr_noise: float | None = typer.Option(None, "--intr-noise", help="Intrinsics noise, fraction (0.1 = ±10 %)."),
    frames: str = typer.Option("10", "--frames", help="A count K (spread over the drive) or frames "
                               "'a:b[:step]' / 'i,j,k' (one frame: 'i:i+1')."),
    trials: int = typer.Option(1, "--trials", min=1, help="Perturbations per stage (each over all frames)."),
    seed: int = typer.Option(0, "--seed"),
    out: Path | None = typer.Option(None, "--out", help="Also write the JSON here (atomically)."),
    weights: Path | None = typer.Option(None, "--weights", help="Folder of cascade checkpoints (stage*.pt)."),
    lens: Path | None = typer.Option(None, "--lens", help="calibration.yaml whose camera the images are re-imaged "
                                     "through (it becomes the ground truth)."),
    distort: str | None = typer.Option(None, "--distort", help="Re-image through the ground-truth K with this "
                                       "distortion 'k1,k2,p1,p2,k3'."),
    solve: bool = typer.Option(False, "--solve", help="Joint extrinsic solve per trial on the first stage's matches."),
    camera: str = typer.Option("image_02", "--camera", help="KITTI raw camera folder."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file."),
) -> None:
    """Correspondence accuracy per cascade stage (EPE against the true projections) as JSON."""
    import json

    from camlidar.errors import InputError
    from camlidar.evaluation.matches import evaluate_matches, parse_distortion
    from camlidar.pipeline import write_json

    if lens is not None and distort is not None:
        raise CamlidarError("give either --lens or --distort, not both")
    if out is not None and out.exists() and not force:
        raise InputError(out, "exists already (use --force to overwrite)")
    lens_arg = lens if lens is not None else (parse_distortion(distort) if distort is not None else None)
    res = evaluate_matches(dataset, ground_truth, stage=stage, rot_noise=rot_noise, trans_noise=trans_noise,
                           intr_noise=intr_noise, frames=frames, trials=trials, seed=seed, weights=weights,
                           lens=lens_arg, solve=solve, camera=camera, device=device)
    if out is not None:
        write_json(out, res)
    from camlidar.outputs import jsonable as _jsonable

    typer.echo(json.dumps(_jsonable(res), indent=2))


@evaluate_app.command("protocol")
def evaluate_protocol_cmd(
    dataset: Path = typer.Argument(..., help="A drive: generic folder or KITTI raw *_sync folder."),
    ground_truth: str = typer.Option(..., "--ground-truth", help="calibration.yaml or kitti:DAY_DIR:image_02."),
    out: Path = typer.Option(..., "--out", help="Folder: runs/NNN/, runs.csv, table.md, errors.png."),
    runs: int = typer.Option(100, "--runs", min=1, help="Number of runs (finished ones are not redone)."),
    intr_noise: float = typer.Option(0.10, "--intr-noise", help="Uniform ± fraction on every initial intrinsic."),
    init: str = typer.Option("gt", "--init", help="Intrinsics noise centre: gt or sfm (SfM run once, cached)."),
    extrinsic: str = typer.Option("motion", "--extrinsic", help="motion (cached motion-based init) or "
                                  "noise:DEG,M (ground truth + uniform per-axis noise)."),
    no_pp_prior: bool = typer.Option(False, "--no-pp-prior", help="No principal-point prior (ablation)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes."),
    frames: str | None = typer.Option(None, "--frames", help="Frames to refine on: 'a:b[:step]' or 'i,j,k'."),
    n_frames: int = typer.Option(12, "--n-frames", help="Frames spread over the drive when --frames is not given."),
    iterations: int = typer.Option(11, "--iterations", min=1, help="Refinement iterations per run (N_total)."),
    intrinsic_iterations: int = typer.Option(5, "--intrinsic-iterations", help="Iterations with free intrinsics."),
    seed: int = typer.Option(0, "--seed", help="Run r uses seed SEED + r."),
    camera: str = typer.Option("image_02", "--camera", help="KITTI raw camera folder."),
    weights: Path | None = typer.Option(None, "--weights", help="Folder of cascade checkpoints (stage*.pt)."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    threads: int | None = typer.Option(None, "--threads", help="torch threads per worker."),
    force: bool = typer.Option(False, "--force", help="Discard earlier runs in --out made with other settings."),
) -> None:
    """Repeated calibrations from noisy initializations (the paper's Table I protocol), resumable."""
    from camlidar.evaluation.protocol import run_protocol
    from camlidar.pipeline import parse_frames

    res = run_protocol(dataset, ground_truth, out, runs=runs, intr_noise=intr_noise, init=init, extrinsic=extrinsic,
                       pp_prior=not no_pp_prior, workers=workers, frames=parse_frames(frames), n_frames=n_frames,
                       iterations=iterations, intrinsic_iterations=intrinsic_iterations, seed=seed, camera=camera,
                       weights=weights, device=device, threads=threads, force=force)
    s = res["summary"]
    typer.echo(f"{len(res['new'])} new runs, {len(res['done'])} resumed; "
               f"translation {s['translation_cm']['mean']:.2f} ± {s['translation_cm']['std']:.2f} cm, "
               f"rotation {s['rotation_deg']['mean']:.3f} ± {s['rotation_deg']['std']:.3f} deg, "
               f"re-projection {s['reprojection_px']['mean']:.2f} ± {s['reprojection_px']['std']:.2f} px")
    typer.echo(f"wrote {out / 'runs.csv'}, {out / 'table.md'}, {out / 'errors.png'}")


@app.command()
def reimage(
    dataset: Path = typer.Argument(..., help="A drive (generic folder or KITTI raw *_sync folder)."),
    ground_truth: str = typer.Option(..., "--ground-truth", help="calibration.yaml or kitti:DAY_DIR:image_02."),
    distortion: str = typer.Option("-0.28,0.09,0.0008,-0.0006,-0.015", "--distortion",
                                   help="The new lens: k1,k2,p1,p2,k3 (focal length chosen to fill the image)."),
    out: Path = typer.Option(..., "--out", "-o"),
    camera: str = typer.Option("image_02", "--camera"),
    frames: str | None = typer.Option(None, "--frames", help="'a:b[:step]' or 'i,j,k'."),
    force: bool = typer.Option(False, "--force"),
) -> None:
    """Re-image a drive through a distorted lens: a real drive with an exactly known lens, for evaluation."""
    from camlidar.data.kitti import load_ground_truth
    from camlidar.data.reimage import reimage_drive
    from camlidar.evaluation.matches import parse_distortion
    from camlidar.pipeline import parse_frames

    gt = load_ground_truth(ground_truth)
    from camlidar.data.reimage import filling_lens

    lens = filling_lens(gt.camera, parse_distortion(distortion))
    path = reimage_drive(dataset, gt, lens, out, camera=camera, frames=parse_frames(frames), force=force)
    typer.echo(f"wrote {path} (ground truth: {path / 'ground_truth.yaml'})")


def main(argv: list[str] | None = None) -> int:
    try:
        app(args=argv, standalone_mode=False)
    except CamlidarError as exc:
        typer.echo(f"camlidar: error: {exc}", err=True)
        return 2
    except KeyboardInterrupt:
        typer.echo("camlidar: interrupted", err=True)
        return 130
    except typer.Exit as exc:
        return exc.exit_code
    except Exception as exc:  # click's usage errors
        if isinstance(exc, _click_exception_types()):
            exc.show()
            return exc.exit_code
        if isinstance(exc, _abort_types()):
            return 1
        raise
    return 0


def _click_exception_types() -> tuple[type, ...]:
    """ClickException from wherever typer takes click: typer >= 0.2x vendors it as typer._click
    (plain ``import click`` then fails, and a usage error became a traceback)."""
    types: list[type] = []
    try:
        from typer._click.exceptions import ClickException as VendoredClickException

        types.append(VendoredClickException)
    except ImportError:
        pass
    try:
        from click.exceptions import ClickException

        types.append(ClickException)
    except ImportError:
        pass
    return tuple(types)


def _abort_types() -> tuple[type, ...]:
    types: list[type] = [typer.Abort]
    try:
        from click.exceptions import Abort

        types.append(Abort)
    except ImportError:
        pass
    return tuple(types)


if __name__ == "__main__":
    sys.exit(main())


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
