"""The paper's evaluation protocol (Table I, issue #9): many calibrations from noisy initializations.

Each run has its own seed (the config's ``refine.seed`` + the run number). Its initial
intrinsics are the ground truth's (``init="gt"``) or the SfM result's (``init="sfm"``),
each of the nine perturbed by +-``intr_noise`` (uniform,
:func:`~camlidar.matching.samples.perturb_intrinsics`: distortion coefficients relative to
a floor so that a zero coefficient moves too, and only plausible lenses). Its initial
extrinsic is the motion-based initialization (``extrinsic="motion"``, the paper's protocol;
the same for every run) or the ground truth with uniform per-axis noise
(``extrinsic=("noise", deg, m)``). SfM and the motion initialization run once, with the
config's ``init`` settings, and are cached in ``DIR/initialization/``.

Every run then goes through the coupled refinement (:class:`camlidar.refinement.Refinement`)
on the same frames, with the settings of one :class:`~camlidar.config.CalibrateConfig` (the
refinement, the matcher, the camera, the frames): those of ``camlidar calibrate``. A finished
run is the folder ``DIR/runs/NNN/`` (calibration.yaml + run.json), moved into place in one
rename, so an interrupted protocol resumes where it stopped; ``runs.csv``, ``table.md`` and
``errors.png`` are rebuilt from all finished runs (:mod:`camlidar.evaluation.results`).
Worker processes (``workers``) each load the matcher and the frames once.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress

from camlidar.config import CalibrateConfig, InitConfig, MatcherConfig, RefineConfig
from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.errors import CamlidarError
from camlidar.evaluation.results import error_summary, finished_runs, load_records, run_name, write_summaries
from camlidar.frames import choose_frames, spread_frames
from camlidar.init.initialize import initialize, write_outputs
from camlidar.init.motion import compensated
from camlidar.matching.samples import perturb_intrinsics, random_extrinsic_error
from camlidar.metrics import POINT_SCANS, calibration_errors
from camlidar.outputs import jsonable
from camlidar.predictors import get_predictor
from camlidar.refinement import Refinement, calibration_params, init_uncertainty

# The protocol's cached SfM initialization has run on 15 frames since session 4
# (benchmarks/protocol_session4): kept as the command's default so its figures stay comparable
# with the committed ones (calibrate's own default, InitConfig.n_frames, is 20).
PROTOCOL_SFM_FRAMES = 15


@dataclass
class ProtocolSettings:
    """Everything that defines the runs (a resumed protocol must not change it)."""

    dataset: str
    ground_truth: str
    config: CalibrateConfig  # refinement, matcher, camera and SfM settings
    frames: list[int]  # the refinement frames, chosen from config.frames / n_frames
    intr_noise: float = 0.10
    init: str = "gt"  # gt | sfm
    extrinsic: str = "motion"  # motion | noise:DEG,M

    @property
    def pp_prior(self) -> bool:
        return self.config.refine.pp_prior_sigma_px is not None

    @property
    def iterations(self) -> int:
        return self.config.refine.n_total

    @property
    def intrinsic_iterations(self) -> int:
        return self.config.refine.n_intr

    @property
    def label(self) -> str:
        """The paper's row name for this setting."""
        return setting_label(self.init, self.pp_prior)

    @property
    def extrinsic_text(self) -> str:
        kind, deg, m = parse_extrinsic(self.extrinsic)
        return "motion-based initialization" if kind == "motion" else f"ground truth ± {deg:g}° / ± {m:g} m per axis"

    @property
    def uses_initialization(self) -> bool:
        """Whether the runs start from the cached SfM + motion initialization."""
        return self.init == "sfm" or parse_extrinsic(self.extrinsic)[0] == "motion"

    def key(self) -> dict[str, Any]:
        """protocol.json: the settings that change the runs' numbers (not the device, not COLMAP's log)."""
        cfg = self.config.to_dict()
        for name in ("frames", "n_frames", "report"):  # the frames are recorded as chosen
            cfg.pop(name)
        cfg["matcher"].pop("device")
        if self.uses_initialization:
            cfg["init"].pop("verbose")
        else:
            cfg.pop("init")
        return {"dataset": self.dataset, "ground_truth": self.ground_truth, "intr_noise": self.intr_noise,
                "init": self.init, "extrinsic": self.extrinsic, "frames": self.frames, "config": cfg}


def parse_extrinsic(spec: str) -> tuple[str, float, float]:
    """'motion' or 'noise:DEG,M' -> (kind, degrees, metres)."""
    s = spec.strip().lower()
    if s == "motion":
        return "motion", 0.0, 0.0
    if s.startswith("noise:"):
        try:
            deg, m = (float(v) for v in s[len("noise:"):].split(","))
        except ValueError:
            raise CamlidarError(f"--extrinsic '{spec}': expected 'motion' or 'noise:DEG,M'") from None
        if deg < 0 or m < 0:
            raise CamlidarError(f"--extrinsic '{spec}': the noise must be non-negative")
        return "noise", deg, m
    raise CamlidarError(f"--extrinsic '{spec}': expected 'motion' or 'noise:DEG,M'")


def setting_label(init: str, pp_prior: bool) -> str:
    """The paper's row name for a setting."""
    return f"{'full' if pp_prior else 'no ppp'}, {'GT' if init == 'gt' else 'COLMAP'} init"


# ---------------------------------------------------------------------------- initialization cache
def cached_initialization(settings: ProtocolSettings, out: Path, progress: bool = True) -> Calibration:
    """SfM camera + motion-based extrinsic, computed once and kept in out/initialization/."""
    path = out / "initialization" / "initial.yaml"
    if path.is_file():
        return Calibration.load(path).require_complete(str(path))
    drive = open_dataset(settings.dataset, **settings.config.source())
    res = initialize(drive, settings.config.init, progress=progress)
    write_outputs(res, out / "initialization", force=True)
    return Calibration.load(path).require_complete(str(path))


def extrinsic_uncertainty(settings: ProtocolSettings, out: Path) -> tuple[float, float] | None:
    """How far the runs' initial extrinsic may be off, as ``camlidar calibrate`` judges it: it
    picks the first cascade stage the same way (the motion initialization's own report, or the
    noise range of ``noise:DEG,M``)."""
    kind, deg, m = parse_extrinsic(settings.extrinsic)
    if kind == "noise":
        return (deg, m)
    report = out / "initialization" / "initialize.json"
    return init_uncertainty(json.loads(report.read_text(encoding="utf-8"))) if report.is_file() else None


def initial_guess(run: int, seed: int, settings: ProtocolSettings, gt: Calibration,
                  cached: Calibration | None) -> Calibration:
    """The run's noisy initial calibration (deterministic in ``seed``)."""
    rng = np.random.default_rng([seed, 17])
    center = gt.camera if settings.init == "gt" else cached.camera  # type: ignore[union-attr]
    cam = center if settings.intr_noise == 0 else perturb_intrinsics(rng, center, settings.intr_noise)
    kind, deg, m = parse_extrinsic(settings.extrinsic)
    if kind == "motion":
        t = cached.T_cam_lidar.copy()  # type: ignore[union-attr]
    else:
        t = random_extrinsic_error(rng, deg, m) @ gt.T_cam_lidar
    return Calibration(cam, t)


# ---------------------------------------------------------------------------- workers
@dataclass
class _Job:
    """One run, as sent to a worker process."""

    run: int
    seed: int
    init: Calibration
    gt: Calibration
    init_uncertainty: tuple[float, float] | None
    refine: RefineConfig
    runs_dir: str


_WORKER: dict[str, Any] = {}


def _worker_init(dataset: str, source: dict, frames: list[int], matcher: MatcherConfig, threads: int | None,
                 init: InitConfig | None = None) -> None:
    """Load the frames (motion-compensated as ``calibrate`` does) and the matcher once per worker
    process."""
    if threads:
        import torch  # deferred: ~1-8 s to import, and only a thread count is set here

        torch.set_num_threads(threads)
    init = init or InitConfig()
    drive = open_dataset(dataset, **source)
    drive = compensated(drive, init.motion_compensation, init.max_range)
    images = [drive[i].load_image() for i in frames]
    scans = [drive[i].load_points() for i in frames]
    _WORKER.update(predictor=get_predictor(matcher, images, scans), images=images, scans=scans,
                   point_scans=[scans[i] for i in spread_frames(len(scans), POINT_SCANS)])


def _do_run(job: _Job) -> dict[str, Any]:
    """One calibration run; its folder appears complete or not at all."""
    t0 = time.perf_counter()
    predictor = _WORKER["predictor"]
    ref = Refinement(_WORKER["images"], _WORKER["scans"], job.init, predictor, job.refine,
                     init_uncertainty=job.init_uncertainty).run()
    final = Calibration(ref.calibration.camera, ref.calibration.T_cam_lidar)
    seconds = time.perf_counter() - t0
    record = {
        "run": job.run,
        "seed": job.seed,
        "initial": calibration_params(job.init),
        "final": calibration_params(final),
        "initial_errors": calibration_errors(job.gt, job.init, scans=_WORKER["point_scans"]),
        "errors": calibration_errors(job.gt, final, scans=_WORKER["point_scans"]),
        "seconds": seconds,
        "iterations": len(ref.iterations),
        "warnings": ref.warnings,
        "stages": predictor.stage_names,
    }
    final.extras = {"camlidar_protocol": {"run": job.run, "seed": job.seed, "iterations": len(ref.iterations)}}
    runs_dir = Path(job.runs_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{run_name(job.run)}.partial-", dir=runs_dir))
    try:
        final.save(tmp / "calibration.yaml")
        job.init.save(tmp / "initial.yaml")
        atomic_write_text(tmp / "run.json", json.dumps(jsonable(record), indent=2))
        dest = runs_dir / run_name(job.run)
        if dest.exists():  # an incomplete leftover (no calibration.yaml): replace it
            shutil.rmtree(dest)
        os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return record


def _run_jobs(jobs: list[_Job], init_args: tuple, workers: int, progress: bool, n_done: int) -> list[int]:
    """Every job, in this process or in ``workers`` spawned ones; the numbers of the runs done."""
    new: list[int] = []
    if not jobs:
        return new
    with Progress(console=Console(stderr=True, quiet=not progress), transient=True) as bar:
        task = bar.add_task(f"protocol: {len(jobs)} runs ({n_done} done before)", total=len(jobs))
        if workers == 1:
            _worker_init(*init_args)
            for job in jobs:
                new.append(_do_run(job)["run"])
                bar.advance(task)
        else:
            # spawn: torch and Embree state are not fork-safe
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                     initargs=init_args) as pool:
                futures = [pool.submit(_do_run, job) for job in jobs]
                for fut in as_completed(futures):
                    new.append(fut.result()["run"])
                    bar.advance(task)
    return new


# ---------------------------------------------------------------------------- the protocol
def _check_arguments(runs: int, workers: int, init: str, intr_noise: float, extrinsic: str,
                     config: CalibrateConfig) -> None:
    if runs < 1:
        raise CamlidarError(f"--runs must be at least 1, got {runs}")
    if workers < 1:
        raise CamlidarError(f"--workers must be at least 1, got {workers}")
    if init not in ("gt", "sfm"):
        raise CamlidarError(f"--init must be 'gt' or 'sfm', got '{init}'")
    if not (0 <= intr_noise < 1):
        raise CamlidarError(f"--intr-noise must be in [0, 1), got {intr_noise}")
    parse_extrinsic(extrinsic)
    config.validate()


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _open_folder(out: Path, settings: ProtocolSettings, force: bool) -> Path:
    """out/runs/, after checking that earlier runs there were made with the same settings."""
    runs_dir = out / "runs"
    settings_path = out / "protocol.json"
    key = jsonable(settings.key())
    if settings_path.is_file():
        old = json.loads(settings_path.read_text(encoding="utf-8"))
        if old != key:
            if not force:
                new_flat, old_flat = _flat(key), _flat(old)
                diff = sorted(k for k in set(new_flat) | set(old_flat) if old_flat.get(k) != new_flat.get(k))
                raise CamlidarError(f"{out}: holds runs made with other settings ({', '.join(diff)}); "
                                    "use another --out or --force to discard them")
            shutil.rmtree(runs_dir, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir.mkdir(exist_ok=True)
    for leftover in runs_dir.glob(".*.partial-*"):  # from an interrupted run
        shutil.rmtree(leftover, ignore_errors=True)
    atomic_write_text(settings_path, json.dumps(key, indent=2))
    return runs_dir


def run_protocol(
    dataset: str | Path,
    ground_truth: str | Path,
    out: str | Path,
    config: CalibrateConfig | None = None,
    *,
    runs: int = 100,
    intr_noise: float = 0.10,
    init: str = "gt",
    extrinsic: str = "motion",
    workers: int = 1,
    threads: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) ``runs`` calibrations; returns {"done": [...], "new": [...], "summary": ..., "out": ...}.

    ``config`` (None: the defaults) holds every setting the runs share with ``camlidar
    calibrate``: the refinement (``refine``: iterations, prior, loss, guard; run r uses seed
    ``refine.seed + r``; no principal-point prior with ``refine.pp_prior_sigma_px`` None), the
    matcher and its weights and device, the camera, the frames (``frames`` or ``n_frames``
    spread over the drive) and the SfM initialization (``init``). ``ground_truth``: a
    calibration.yaml or a spec such as ``kitti:DAY_DIR:image_02``; it sets the noise centre for
    ``init="gt"`` and measures the errors, nothing else. ``force`` discards earlier runs made
    with other settings (otherwise that is an error).
    """
    config = config or CalibrateConfig()
    _check_arguments(runs, workers, init, intr_noise, extrinsic, config)
    out = Path(out)
    gt = load_ground_truth(ground_truth).require_complete(str(ground_truth))
    drive = open_dataset(dataset, **config.source())
    if (gt.camera.width, gt.camera.height) != drive.image_size():
        raise CamlidarError(f"ground truth camera is {gt.camera.width}x{gt.camera.height} but the images of "
                            f"{drive.root} are {drive.image_size()[0]}x{drive.image_size()[1]}")
    settings = ProtocolSettings(
        dataset=str(dataset), ground_truth=str(ground_truth), config=config,
        frames=choose_frames(config.frames, len(drive), config.n_frames), intr_noise=float(intr_noise), init=init,
        extrinsic=extrinsic.strip().lower(),
    )
    runs_dir = _open_folder(out, settings, force)
    cached = cached_initialization(settings, out, progress) if settings.uses_initialization else None
    done = set(finished_runs(runs_dir))
    uncertainty = extrinsic_uncertainty(settings, out)
    base = config.refine
    refine = replace(base, n_intr=min(base.n_intr, base.n_total))
    jobs = [_Job(r, base.seed + r, initial_guess(r, base.seed + r, settings, gt, cached), gt, uncertainty,
                 replace(refine, seed=base.seed + r), str(runs_dir))
            for r in range(1, runs + 1) if r not in done]
    init_args = (str(dataset), config.source(), settings.frames, config.matcher, threads, config.init)
    new = _run_jobs(jobs, init_args, workers, progress, len(done))
    records = [r for r in load_records(runs_dir, gt) if r["run"] <= runs]
    write_summaries(out, records, settings)
    return {"done": sorted(done), "new": sorted(new), "summary": error_summary(records), "out": str(out)}
