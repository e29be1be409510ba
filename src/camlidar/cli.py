"""The ``camlidar`` command line: a thin typer layer over the Python API.

Each command parses its options and calls one function of the package. The API modules are
imported inside the commands (they bring scipy, pycolmap and, for the network, torch) so
that ``camlidar --help`` stays fast. Errors the user can cause
(:class:`~camlidar.errors.CamlidarError`) print one line and exit with code 2. Third-party
logs are quiet unless ``--verbose``; Python warnings are shown once each, as one line.
"""

from __future__ import annotations

import json
import signal
import sys
import warnings
from pathlib import Path

import typer

try:
    from typer._click.exceptions import ClickException as _VendoredClickException
except ImportError:
    _VendoredClickException = None
try:
    from click.exceptions import Abort as _ClickAbort
    from click.exceptions import ClickException as _ClickException
except ImportError:
    _ClickAbort = _ClickException = None

from camlidar.config import CalibrateConfig, InitConfig
from camlidar.data.calibration import Calibration
from camlidar.data.formats import export_calibration
from camlidar.data.kitti import load_ground_truth
from camlidar.data.reimage import reimage_with_distortion
from camlidar.errors import CamlidarError, InputError
from camlidar.frames import SYNTAX, parse_frame_spec
from camlidar.outputs import jsonable, write_json
from camlidar.params import parse_distortion
from camlidar.report.summary import inspect_lines, summary_table, verdict_line

app = typer.Typer(
    name="camlidar",
    help="Target-less joint intrinsic and extrinsic camera-LiDAR calibration.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
evaluate_app = typer.Typer(help="Measure accuracy against ground truth.", no_args_is_help=True)
app.add_typer(evaluate_app, name="evaluate")

# Options shared by `calibrate` and `evaluate protocol`: declared once. None means "as in
# --config, else the default" (camlidar.config).
CONFIG = typer.Option(None, "--config", help="Settings file (YAML or JSON; a run's log.json repeats that run).")
FRAMES = typer.Option(None, "--frames", help=f"Frames to refine on: {SYNTAX}.")
N_FRAMES = typer.Option(None, "--n-frames", min=1, help="Frames spread over the drive when --frames is not given "
                        "(default: 12).")
SEED = typer.Option(None, "--seed", help="Seed of the refinement's sampling (default: 0).")
DEVICE = typer.Option(None, "--device", help="cpu or cuda (default: cpu).")
NO_PP_PRIOR = typer.Option(False, "--no-pp-prior", help="No prior on the principal point (ablation).")
ITERATIONS = typer.Option(None, "--iterations", min=1, help="Total refinement iterations N_total (default: 11).")
INTR_ITERATIONS = typer.Option(None, "--intrinsic-iterations", min=0, help="Iterations with free intrinsics "
                               "(default: 5).")
WEIGHTS = typer.Option(None, "--weights", help="Folder of cascade checkpoints (stage*.pt).")
CAMERA = typer.Option(None, "--camera", help="KITTI raw camera folder (default: image_02).")
IMAGE_TOPIC = typer.Option(None, "--image-topic", help="ROS bag: the Image or CompressedImage topic (default: the "
                           "bag's only one; `camlidar topics BAG` lists them).")
LIDAR_TOPIC = typer.Option(None, "--lidar-topic", help="ROS bag: the PointCloud2 topic (default: the bag's only one).")
MATCHER = typer.Option(None, "--matcher", help="Correspondences: 'network' (learned cascade) or 'edges' (LiDAR "
                       "contours matched to image edges, no weights) (default: network).")
VERBOSE = typer.Option(False, "--verbose", "-v", help="Show COLMAP's and the other libraries' own logs.")
FEATURES = typer.Option(None, "--features", help="SfM image features: 'xfeat' (XFeat + LighterGlue), 'sift' "
                        "(COLMAP's), or 'auto': xfeat when installed, else sift (default: sift).")
NO_MOTION_COMP = typer.Option(False, "--no-motion-compensation", help="Use the scans as recorded: do not bring "
                              "each scan to its image's time along the LiDAR odometry (for comparison).")


def build_config(config: Path | None = None, *, frames: str | None = None, n_frames: int | None = None,
                 seed: int | None = None, device: str | None = None, no_pp_prior: bool = False,
                 iterations: int | None = None, intrinsic_iterations: int | None = None,
                 weights: Path | None = None, camera: str | None = None, matcher: str | None = None,
                 verbose: bool = False, no_motion_compensation: bool = False,
                 features: str | None = None, image_topic: str | None = None,
                 lidar_topic: str | None = None) -> CalibrateConfig:
    """The settings tree: the --config file (or the defaults) with the options given on top."""
    cfg = CalibrateConfig.load(config) if config is not None else CalibrateConfig()
    if frames is not None:
        parse_frame_spec(frames)  # a bad spec fails here, before any work
        cfg.frames = frames
    for obj, key, value in ((cfg, "n_frames", n_frames), (cfg, "camera", camera), (cfg.refine, "seed", seed),
                            (cfg.refine, "n_total", iterations), (cfg.refine, "n_intr", intrinsic_iterations),
                            (cfg.matcher, "device", device), (cfg.matcher, "kind", matcher),
                            (cfg.init, "features", features), (cfg, "image_topic", image_topic),
                            (cfg, "lidar_topic", lidar_topic)):
        if value is not None:
            setattr(obj, key, value)
    if weights is not None:
        cfg.matcher.weights = str(weights)
    if no_pp_prior:
        cfg.refine.pp_prior_sigma_px = None
    if verbose:
        cfg.init.verbose = True
    if no_motion_compensation:
        cfg.init.motion_compensation = False
    cfg.validate("the command line" if config is None else str(config))
    return cfg


@app.command()
def inspect(
    calibration: Path = typer.Argument(..., help="A calibration.yaml file."),
) -> None:
    """Check a calibration.yaml: parse it, report the lens's valid radius and plausibility."""
    typer.echo("\n".join(inspect_lines(Calibration.load(calibration))))


@app.command()
def initialize(
    dataset: Path = typer.Argument(..., help="A drive: generic folder (images/ + scans/), a KITTI raw drive or a "
                                   "ROS bag."),
    out: Path = typer.Option(..., "--out", help="Output folder for initial.yaml and initialize.json."),
    n_frames: int = typer.Option(20, "--n-frames", min=3, help="Number of frames N_init for SfM and hand-eye."),
    camera_guess: Path = typer.Option(None, "--camera", help="Optional calibration.yaml whose camera seeds SfM."),
    hold_camera: bool = typer.Option(False, "--hold-camera", help="The --camera is known: keep it as it is and "
                                     "find the extrinsic for it."),
    image_topic: str | None = IMAGE_TOPIC,
    lidar_topic: str | None = LIDAR_TOPIC,
    features: str | None = FEATURES,
    no_motion_compensation: bool = NO_MOTION_COMP,
    verbose: bool = VERBOSE,
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
) -> None:
    """Target-less initialization: intrinsics by SfM, extrinsic by aligning camera and LiDAR motion."""
    from camlidar.pipeline import initialize_job

    _quiet_warnings(verbose)
    init_cfg = InitConfig(n_frames=n_frames, verbose=verbose, motion_compensation=not no_motion_compensation)
    init_cfg.features = features or init_cfg.features
    init_cfg.validate("the command line")
    result, (yaml_p, json_p) = initialize_job(dataset, out, init_cfg,
                                              camera_guess=camera_guess, force=force,
                                              image_topic=image_topic, lidar_topic=lidar_topic,
                                              hold_camera=hold_camera)
    c = result.calibration.camera
    sfm = result.report["sfm"]
    typer.echo(f"camera: fx={c.fx:.2f} fy={c.fy:.2f} cx={c.cx:.2f} cy={c.cy:.2f} "
               f"(SfM registered {sfm['registered']}/{sfm['input_frames']}, {sfm['mean_reprojection_px']:.2f} px)")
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
    sweep: str = typer.Option("rolling", "--sweep",
                              help="rolling: each firing measured at its own time as the car moves, scans with a "
                                   "time column and a lidar.yaml; instant: every scan from one pose."),
    speed: float | None = typer.Option(None, "--speed", metavar="M_PER_S",
                                       help="Mean speed while moving, m/s (default: the trajectory's own, 5-10)."),
    rig: str = typer.Option("kitti", "--rig", help="Where the LiDAR sits: kitti (0.27 m behind the camera), "
                            "roof (1.0 m behind and above) or van (1.48 m)."),
    lever_arm: str | None = typer.Option(None, "--lever-arm", metavar="X,Y,Z",
                                         help="The LiDAR's position in the camera frame, metres (x right, y down, "
                                              "z forward; e.g. 0,-0.5,-1.2), instead of --rig."),
    cameras: str = typer.Option("front", "--cameras", help="Cameras around the LiDAR, comma-separated, from "
                                "front, left, right (45 deg to each side, overlapping the front one's view): "
                                "the first writes images/, the others images_NAME/ and ground_truth_NAME.yaml."),
    time_offset: float = typer.Option(0.0, "--time-offset", metavar="S",
                                      help="Camera clock offset: seconds added to the recorded image times."),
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
    from camlidar.sim.drive import build_camera, parse_lever_arm, simulate_drive

    arm = parse_lever_arm(lever_arm) if lever_arm is not None else None
    cam = build_camera(camera, camera_yaml, dict(fx=fx, fy=fy, cx=cx, cy=cy, k1=k1, k2=k2, p1=p1, p2=p2, k3=k3,
                                                 width=width, height=height))
    path = simulate_drive(out, frames=frames, seed=seed, camera=cam, lidar=lidar, trajectory=trajectory,
                          depth=depth, progress=progress, force=force, moving=moving, sweep=sweep, speed=speed,
                          time_offset=time_offset, rig=rig, lever_arm=arm,
                          cameras=tuple(c.strip() for c in cameras.split(",") if c.strip()))
    typer.echo(f"wrote {frames} frames to {path} (ground truth: {path / 'ground_truth.yaml'})")


@app.command()
def convert(
    calibration: str = typer.Argument(
        ..., help="A calibration.yaml, or a ground-truth spec such as kitti:DAY_DIR:image_02[:raw]."
    ),
    to: str = typer.Option(..., "--to", help="Output format: opencv | ros | kitti | ros2-launch | urdf."),
    out: Path = typer.Option(..., "--out", help="Output file (opencv, ros, ros2-launch, urdf) or folder (kitti)."),
    camera: str = typer.Option("image_02", help="Camera name written (ROS camera_name and frame; KITTI camera "
                               "slot)."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing files."),
) -> None:
    """Write a calibration in OpenCV, ROS camera_info, KITTI raw, ROS 2 launch (static transform) or URDF format."""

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
    from camlidar.pipeline import joint_solve_job

    prior = None if no_pp_prior else ("auto" if pp_prior is None else pp_prior)
    res = joint_solve_job(correspondences, init, out, free=free, loss_scale_px=loss_scale, pp_prior_sigma_px=prior,
                          max_iterations=max_iterations, force=force)
    typer.echo(res.report())
    typer.echo(f"wrote {out}")


@app.command()
def topics(
    bag: Path = typer.Argument(..., help="A ROS 1 .bag or a ROS 2 bag folder (.db3 / .mcap)."),
) -> None:
    """List a bag's topics: message type, count and rate; the image and point-cloud ones first."""
    from camlidar.data.bag import list_topics

    if not bag.exists():
        raise InputError(bag, "bag not found")
    found = list_topics(bag)
    order = {"image": 0, "point cloud": 1, "camera info": 2}
    rows = sorted(found, key=lambda t: (order.get(t.kind, 3), t.name))
    width = max([len(t.name) for t in rows] + [5])
    typer.echo(f"{'topic':<{width}}  {'kind':<11}  {'messages':>8}  {'rate':>8}  type")
    for t in rows:
        rate = f"{t.rate_hz:.1f} Hz" if t.rate_hz else "-"
        typer.echo(f"{t.name:<{width}}  {t.kind:<11}  {t.count:>8}  {rate:>8}  {t.msgtype}")
    if not rows:
        typer.echo("(no topics)")


@app.command("write-bag")
def write_bag_cmd(
    dataset: Path = typer.Argument(..., help="A drive: generic folder or KITTI raw *_sync folder."),
    out: Path = typer.Argument(..., help="The bag to write: NAME.bag (ROS 1) or a new folder (ROS 2)."),
    ros: int = typer.Option(2, "--ros", min=1, max=2, help="ROS 1 (.bag) or ROS 2 (folder)."),
    image_topic: str = typer.Option("/camera/image_raw", "--image-topic"),
    lidar_topic: str = typer.Option("/lidar/points", "--lidar-topic"),
    encoding: str = typer.Option("rgb8", "--encoding", help="rgb8, bgr8, mono8, bayer_rggb8 or png (compressed)."),
    time_field: str = typer.Option("t", "--time-field", help="Per-point time as a driver writes it: t (Ouster, "
                                   "uint32 ns), time (Velodyne, float32 s), timestamp (Hesai, absolute s) or none."),
    storage: str = typer.Option("sqlite3", "--storage", help="ROS 2 storage: sqlite3 (.db3) or mcap."),
    camera: list[str] | None = typer.Option(None, "--camera", help="KITTI camera folder or a folder's "
                                            "images_NAME; repeat for several cameras (topics /NAME/image_raw)."),
) -> None:
    """Write a drive as a ROS 1 or ROS 2 bag (Image + PointCloud2), e.g. a simulated one to try the bag readers."""
    from camlidar.data.bag_write import ENCODINGS, TIME_STYLES, write_bag
    from camlidar.data.dataset import open_dataset

    if encoding not in ENCODINGS or time_field not in TIME_STYLES or storage not in ("sqlite3", "mcap"):
        raise CamlidarError(f"--encoding must be one of {', '.join(ENCODINGS)}, --time-field one of "
                            f"{', '.join(TIME_STYLES)}, --storage sqlite3 or mcap")
    cams = list(camera or [])
    if len(cams) <= 1:
        drives = {image_topic: open_dataset(dataset, camera=cams[0] if cams else "image_02")}
    else:
        names = {c: c.removeprefix("images_") if c != "images" else "front" for c in cams}
        drives = {f"/{names[c]}/image_raw": open_dataset(dataset, camera=c) for c in cams}
    path = write_bag(drives, out, ros=ros, lidar_topic=lidar_topic, encoding=encoding,
                     time_style=time_field, storage=storage)
    n = len(next(iter(drives.values())))
    typer.echo(f"wrote {path} ({n} images on each of {', '.join(drives)}; scans on {lidar_topic})")


@app.command()
def calibrate(
    dataset: Path = typer.Argument(..., help="A drive: generic folder, KITTI raw *_sync folder or ROS bag."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for the results."),
    init: Path | None = typer.Option(None, "--init", help="calibration.yaml: its sections replace the init. A "
                                     "camera alone is taken as known: it is kept as it is and the extrinsic is "
                                     "found for it."),
    config: Path | None = CONFIG,
    camera: list[str] | None = typer.Option(None, "--camera", help="KITTI raw camera folder (default: image_02) "
                                            "or a folder's images_NAME; repeat for several cameras beside one "
                                            "LiDAR (one calibration each, OUT/NAME/, and rig.yaml / rig.html)."),
    image_topic: list[str] | None = typer.Option(None, "--image-topic", help="ROS bag: the Image or "
                                                 "CompressedImage topic (default: the bag's only one); repeat "
                                                 "for several cameras, as --camera."),
    lidar_topic: str | None = LIDAR_TOPIC,
    camera_info_topic: str | None = typer.Option(None, "--camera-info-topic", help="ROS bag: a CameraInfo topic "
                                                 "whose lens is taken as known, as --init's camera (the extrinsic "
                                                 "is found for it with no guess; --init's camera takes precedence)."),
    frames: str | None = FRAMES,
    n_frames: int | None = N_FRAMES,
    seed: int | None = SEED,
    device: str | None = DEVICE,
    no_pp_prior: bool = NO_PP_PRIOR,
    iterations: int | None = ITERATIONS,
    intrinsic_iterations: int | None = INTR_ITERATIONS,
    weights: Path | None = WEIGHTS,
    matcher: str | None = MATCHER,
    features: str | None = FEATURES,
    no_motion_compensation: bool = NO_MOTION_COMP,
    verbose: bool = VERBOSE,
    force: bool = typer.Option(False, "--force", help="Overwrite an earlier result in --out."),
) -> None:
    """Calibrate camera intrinsics and LiDAR-to-camera extrinsics jointly, with no target and no guess."""
    from camlidar.pipeline import calibrate as run_calibrate

    _quiet_warnings(verbose)
    cameras, topics = list(camera or []), list(image_topic or [])
    cfg = build_config(config, frames=frames, n_frames=n_frames, seed=seed, device=device, no_pp_prior=no_pp_prior,
                       iterations=iterations, intrinsic_iterations=intrinsic_iterations, weights=weights,
                       camera=cameras[0] if len(cameras) == 1 else None, matcher=matcher, verbose=verbose,
                       no_motion_compensation=no_motion_compensation, features=features,
                       image_topic=topics[0] if len(topics) == 1 else None, lidar_topic=lidar_topic)
    if len(cameras) > 1 or len(topics) > 1:
        if init is not None or camera_info_topic is not None:
            raise CamlidarError("--init and --camera-info-topic take one camera: calibrate a rig with no guess")
        if cameras and topics:
            raise CamlidarError("name a rig's cameras with --camera (folders) or --image-topic (bags), not both")
        _calibrate_rig(dataset, out, cfg, cameras or topics, force)
        return
    init_calib = Calibration.load(init) if init is not None else None
    if camera_info_topic is not None:
        from camlidar.data.bag import camera_info

        cam = camera_info(dataset, camera_info_topic)
        if init_calib is None:
            init_calib = Calibration(cam, None)
        elif init_calib.camera is None:
            init_calib = Calibration(cam, init_calib.T_cam_lidar)
    res = run_calibrate(dataset, out, cfg, init=init_calib, force=force,
                        command="camlidar " + " ".join(sys.argv[1:]))
    _print_result(res)
    _exit_on_verdict(res.assessment.verdict)


def _calibrate_rig(dataset: Path, out: Path, cfg: CalibrateConfig, cameras: list[str], force: bool) -> None:
    from camlidar.rig import calibrate_rig

    res = calibrate_rig(dataset, out, cfg, cameras, force=force, command="camlidar " + " ".join(sys.argv[1:]))
    failed = False
    for cam, o in res.cameras.items():
        a = o.assessment
        typer.echo(f"{cam}: {verdict_line(a)}")
        failed |= o.assessment.verdict.status == "failed"
    for key, r in res.relative.items():
        ep = r["epipolar"]
        fig = (f"epipolar consistency {ep['median_sampson_px']:.2f} px (median, {sum(ep['matches'])} matches)"
               if ep["median_sampson_px"] is not None else f"no epipolar check: {ep['reason']}")
        t = r["translation_m"]
        typer.echo(f"{key}: translation {t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f} m, rotation {r['rotation_deg']:.2f} deg; "
                   f"{fig}")
    typer.echo(f"rig: {res.out_dir / 'rig.html'}")
    c = res.consistency
    typer.echo(f"rig: {c['status']}" + (f": {c['reason']}" if c["reason"] else ""))
    if failed or c["status"] == "inconsistent":
        raise typer.Exit(3)


def _print_result(res, errors: dict | None = None) -> None:
    unc = {k: (float("nan") if v is None else v) for k, v in res.assessment.uncertainty.items()}
    typer.echo(summary_table(res.calibration, unc, errors))
    for w in res.warnings:
        typer.echo(f"warning: {w}")
    typer.echo(f"report: {res.out_dir / 'report.html'}")
    typer.echo(verdict_line(res.assessment))


def _exit_on_verdict(verdict) -> None:
    """Exit code 3 for a failed result (its files are written all the same)."""
    if verdict.status == "failed":
        raise typer.Exit(3)


def _quiet_warnings(verbose: bool) -> None:
    """Python warnings once each, as one line in words (all of them, as they come, with --verbose)."""
    warnings.simplefilter("default" if verbose else "once")

    def show(message, category, filename, lineno, file=None, line=None):
        typer.echo(f"camlidar: note: {message} ({category.__name__} from {Path(filename).name})", err=True)

    if not verbose:
        warnings.showwarning = show


@app.command()
def check(
    dataset: Path = typer.Argument(..., help="A drive: generic folder, KITTI raw *_sync folder or ROS bag."),
    calibration: Path = typer.Option(..., "--calibration", "-c", help="The calibration.yaml to check."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Folder for check.yaml and check.jpg (optional)."),
    camera: str | None = CAMERA,
    image_topic: str | None = IMAGE_TOPIC,
    lidar_topic: str | None = LIDAR_TOPIC,
    frames: str | None = typer.Option(None, "--frames", help=f"Frames to check on: {SYNTAX} (default: 20 spread "
                                      "over the drive)."),
    no_motion_compensation: bool = NO_MOTION_COMP,
    verbose: bool = VERBOSE,
    force: bool = typer.Option(False, "--force", help="Overwrite an earlier check in --out."),
) -> None:
    """Check an existing calibration on a drive: a verdict (good / uncertain / failed) and its estimated error."""
    from camlidar.trust.check import check as run_check

    _quiet_warnings(verbose)
    res = run_check(dataset, calibration, out, camera=camera, frames=frames,
                    motion_compensation=not no_motion_compensation, force=force,
                    image_topic=image_topic, lidar_topic=lidar_topic)
    a = res.assessment
    p = a.probe
    typer.echo(f"checked on {len(res.frames)} frames in {res.seconds['total']:.0f} s; edge agreement "
               f"{p.score_given:.4f} as given, {p.score_best:.4f} at its best nearby")
    for w in res.warnings:
        typer.echo(f"warning: {w}")
    if res.out_dir is not None:
        typer.echo(f"check: {res.out_dir / 'check.yaml'}")
    typer.echo(verdict_line(a))
    _exit_on_verdict(a.verdict)


@app.command()
def demo(
    out: Path | None = typer.Option(None, "--out", "-o", help="Folder for the demo (default: ./camlidar-demo)."),
    frames: int = typer.Option(24, "--frames", min=3, help="Frames to simulate."),
    seed: int = typer.Option(0, "--seed"),
    verbose: bool = VERBOSE,
    force: bool = typer.Option(False, "--force", help="Overwrite an earlier demo in --out."),
) -> None:
    """Simulate a drive (the embedded default), calibrate it with no initial guess, compare with the truth."""
    from camlidar.demo import run_demo

    _quiet_warnings(verbose)
    res = run_demo(out, frames=frames, seed=seed, force=force, verbose=verbose)
    _print_result(res.result, res.errors)


@evaluate_app.command("matches")
def evaluate_matches_cmd(
    dataset: Path = typer.Argument(..., help="A drive: generic folder, KITTI raw *_sync folder or ROS bag."),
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
    image_topic: str | None = IMAGE_TOPIC,
    lidar_topic: str | None = LIDAR_TOPIC,
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file."),
) -> None:
    """Correspondence accuracy per cascade stage (EPE against the true projections) as JSON."""
    from camlidar.evaluation.matches import evaluate_matches

    if lens is not None and distort is not None:
        raise CamlidarError("give either --lens or --distort, not both")
    if out is not None and out.exists() and not force:
        raise InputError(out, "exists already (use --force to overwrite)")
    lens_arg = lens if lens is not None else (parse_distortion(distort, "--distort") if distort is not None else None)
    res = evaluate_matches(dataset, ground_truth, stage=stage, rot_noise=rot_noise, trans_noise=trans_noise,
                           intr_noise=intr_noise, frames=frames, trials=trials, seed=seed, weights=weights,
                           lens=lens_arg, solve=solve, camera=camera, device=device,
                           image_topic=image_topic, lidar_topic=lidar_topic)
    if out is not None:
        write_json(out, res)
    typer.echo(json.dumps(jsonable(res), indent=2))


@evaluate_app.command("protocol")
def evaluate_protocol_cmd(
    dataset: Path = typer.Argument(..., help="A drive: generic folder, KITTI raw *_sync folder or ROS bag."),
    ground_truth: str = typer.Option(..., "--ground-truth", help="calibration.yaml or kitti:DAY_DIR:image_02."),
    out: Path = typer.Option(..., "--out", help="Folder: runs/NNN/, runs.csv, table.md, errors.png."),
    runs: int = typer.Option(100, "--runs", min=1, help="Number of runs (finished ones are not redone)."),
    intr_noise: float = typer.Option(0.10, "--intr-noise", help="Uniform ± fraction on every initial intrinsic."),
    init: str = typer.Option("gt", "--init", help="Intrinsics noise centre: gt or sfm (SfM run once, cached)."),
    extrinsic: str = typer.Option("motion", "--extrinsic", help="motion (cached motion-based init) or "
                                  "noise:DEG,M (ground truth + uniform per-axis noise)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes."),
    threads: int | None = typer.Option(None, "--threads", help="torch threads per worker."),
    config: Path | None = CONFIG,
    camera: str | None = CAMERA,
    image_topic: str | None = IMAGE_TOPIC,
    lidar_topic: str | None = LIDAR_TOPIC,
    frames: str | None = FRAMES,
    n_frames: int | None = N_FRAMES,
    seed: int | None = typer.Option(None, "--seed", help="Run r uses seed SEED + r (default: 0)."),
    device: str | None = DEVICE,
    no_pp_prior: bool = NO_PP_PRIOR,
    iterations: int | None = ITERATIONS,
    intrinsic_iterations: int | None = INTR_ITERATIONS,
    weights: Path | None = WEIGHTS,
    no_motion_compensation: bool = NO_MOTION_COMP,
    force: bool = typer.Option(False, "--force", help="Discard earlier runs in --out made with other settings."),
) -> None:
    """Repeated calibrations from noisy initializations (the paper's Table I protocol), resumable."""
    from camlidar.evaluation.protocol import PROTOCOL_SFM_FRAMES, run_protocol

    cfg = build_config(config, frames=frames, n_frames=n_frames, seed=seed, device=device, no_pp_prior=no_pp_prior,
                       iterations=iterations, intrinsic_iterations=intrinsic_iterations, weights=weights,
                       camera=camera, no_motion_compensation=no_motion_compensation,
                       image_topic=image_topic, lidar_topic=lidar_topic)
    if config is None:
        cfg.init.n_frames = PROTOCOL_SFM_FRAMES
    res = run_protocol(dataset, ground_truth, out, cfg, runs=runs, intr_noise=intr_noise, init=init,
                       extrinsic=extrinsic, workers=workers, threads=threads, force=force)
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
    frames: str | None = typer.Option(None, "--frames", help=f"Frames to re-image: {SYNTAX} (default: all)."),
    force: bool = typer.Option(False, "--force"),
) -> None:
    """Re-image a drive through a distorted lens: a real drive with an exactly known lens, for evaluation."""

    path = reimage_with_distortion(dataset, ground_truth, distortion, out, camera=camera,
                                   frames=parse_frame_spec(frames), force=force)
    typer.echo(f"wrote {path} (ground truth: {path / 'ground_truth.yaml'})")


def main(argv: list[str] | None = None) -> int:
    received: list[int] = []
    previous = _install_signal_handlers(received)
    try:
        rc = app(args=argv, standalone_mode=False)
    except CamlidarError as exc:
        typer.echo(f"camlidar: error: {exc}", err=True)
        return 2
    except OSError as exc:
        # A full disk, a read-only or vanished folder: the user's environment, said in one line
        # like a bad input file (a full disk was a traceback).
        where = f"{exc.filename}: " if exc.filename else ""
        typer.echo(f"camlidar: error: {where}{exc.strerror or exc}", err=True)
        return 2
    except KeyboardInterrupt:
        return _interrupted(received)
    except typer.Exit as exc:
        return exc.exit_code
    except Exception as exc:  # click's usage errors
        if isinstance(exc, _click_exception_types()):
            exc.show()
            return exc.exit_code
        if isinstance(exc, _abort_types()):
            return 1
        raise
    finally:
        _restore_signal_handlers(previous)
    if received or rc == 130:
        # typer turns KeyboardInterrupt into a silent Exit(130) on its way out
        return _interrupted(received)
    return rc if isinstance(rc, int) else 0


def _install_signal_handlers(received: list[int]) -> dict[int, object]:
    """SIGINT and SIGTERM raise KeyboardInterrupt, noting which came: one path (the ``finally``
    clauses that remove temporary and staging folders) for Ctrl-C and for a ``kill``."""

    def handler(signum, frame):
        received.append(signum)
        raise KeyboardInterrupt

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread: leave signals alone
            break
    return previous


def _restore_signal_handlers(previous: dict[int, object]) -> None:
    for sig, old in previous.items():
        signal.signal(sig, old)


def _interrupted(received: list[int]) -> int:
    """One line, and the shell's code for death by that signal: 130 for SIGINT, 143 for SIGTERM."""
    typer.echo("camlidar: interrupted", err=True)
    return 143 if received and received[0] == signal.SIGTERM else 130


def _click_exception_types() -> tuple[type, ...]:
    """ClickException from wherever typer takes click: typer >= 0.2x vendors it as typer._click
    (plain ``import click`` then fails, and a usage error became a traceback)."""
    return tuple(t for t in (_VendoredClickException, _ClickException) if t is not None)


def _abort_types() -> tuple[type, ...]:
    return tuple(t for t in (typer.Abort, _ClickAbort) if t is not None)


if __name__ == "__main__":
    sys.exit(main())


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
