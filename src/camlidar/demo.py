"""``camlidar demo``: simulate the embedded default drive, calibrate it with no guess, measure the errors."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from camlidar.config import CalibrateConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.errors import CamlidarError
from camlidar.frames import spread_scans
from camlidar.metrics import POINT_SCANS, calibration_errors
from camlidar.pipeline import CalibrateOutcome, calibrate
from camlidar.sim.drive import simulate_drive

DEFAULT_FOLDER = Path("camlidar-demo")
# 8 refinement frames keep the demo within ~5 minutes on 2 CPU cores.
DEMO_REFINE_FRAMES = 8


@dataclass
class DemoOutcome:
    result: CalibrateOutcome
    errors: dict[str, dict[str, float]]  # "initialization" and "final" against the simulator's truth


def free_demo_dir(base: Path = DEFAULT_FOLDER) -> Path:
    """The first of base, base-2, base-3 … without a finished demo in it."""
    k = 1
    while True:
        cand = base if k == 1 else base.with_name(f"{base.name}-{k}")
        if not (cand / "calibration" / "calibration.yaml").exists():
            return cand
        k += 1


def run_demo(out: str | Path | None = None, frames: int = 24, seed: int = 0, force: bool = False,
             progress: bool = True, verbose: bool = False) -> DemoOutcome:
    """Simulate a drive (kitti lens, 64-beam LiDAR, turns), calibrate it without any guess, and
    compare with the simulator's ground truth (read only for the error table)."""
    if out is None:
        root = free_demo_dir()
    else:
        root = Path(out)
        if (root / "calibration" / "calibration.yaml").exists() and not force:
            raise CamlidarError(f"{root}: already holds a demo result; use --force to overwrite it")
    drive_dir = root / "drive"
    if not (drive_dir / "ground_truth.yaml").exists() or force:
        simulate_drive(drive_dir, frames=frames, seed=seed, camera="kitti", lidar="hdl64", trajectory="turns",
                       progress=progress, force=True)
    gt = Calibration.load(drive_dir / "ground_truth.yaml")
    config = CalibrateConfig(n_frames=DEMO_REFINE_FRAMES)
    config.refine.seed = seed
    config.init.verbose = verbose
    res = calibrate(drive_dir, root / "calibration", config, force=True, ground_truth=gt, progress=progress,
                    command=f"camlidar demo --out {root} --frames {frames} --seed {seed}")
    scans = spread_scans(open_dataset(drive_dir), POINT_SCANS)
    errors = {
        "initialization": calibration_errors(gt, res.initial, scans=scans),
        "final": calibration_errors(gt, res.calibration, scans=scans),
    }
    return DemoOutcome(res, errors)
