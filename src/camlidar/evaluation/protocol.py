"""The paper's evaluation protocol (Table I, issue #9): many calibrations from noisy initializations.

Each run has its own seed. Its initial intrinsics are the ground truth's (``init="gt"``) or
the SfM result's (``init="sfm"``), each of the nine perturbed by +-``intr_noise`` (uniform,
:func:`~camlidar.matching.samples.perturb_intrinsics`: distortion coefficients relative to
a floor so that a zero coefficient moves too, and only plausible lenses). Its initial
extrinsic is the motion-based initialization (``extrinsic="motion"``, the paper's protocol;
the same for every run) or the ground truth with uniform per-axis noise
(``extrinsic=("noise", deg, m)``). SfM and the motion initialization run once and are
cached in ``DIR/initialization/``.

Every run then goes through the coupled refinement of :mod:`camlidar.pipeline` on the
same frames. A finished run is the folder ``DIR/runs/NNN/`` (calibration.yaml + run.json),
moved into place in one rename, so an interrupted protocol resumes where it stopped;
``runs.csv``, ``table.md`` and ``errors.png`` are rebuilt from all finished runs.
Worker processes (``workers``) each load the cascade and the frames once.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from camlidar.data.calibration import Calibration, atomic_write_bytes, atomic_write_text
from camlidar.errors import CamlidarError
from camlidar.outputs import jsonable as _jsonable

PARAM_COLUMNS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "rx", "ry", "rz", "tx", "ty", "tz")
ERROR_COLUMNS = ("translation_cm", "rotation_deg", "reprojection_px")

# Table I of the paper: (translation cm, rotation deg, re-projection px), mean and std over 100 runs.
PAPER_TABLE = {
    "full, GT init": ((2.27, 0.09), (0.106, 0.019), (1.14, 0.24)),
    "full, COLMAP init": ((2.34, 0.12), (0.108, 0.028), (1.25, 0.38)),
    "no ppp, GT init": ((2.48, 0.24), (0.241, 0.117), (4.11, 1.84)),
}


@dataclass
class ProtocolSettings:
    """Everything that defines the runs (a resumed protocol must not change it)."""

    dataset: str
    ground_truth: str
    intr_noise: float = 0.10
    init: str = "gt"  # gt | sfm
    extrinsic: str = "motion"  # motion | noise:DEG,M
    pp_prior: bool = True
    frames: list[int] | None = None
    iterations: int = 11
    intrinsic_iterations: int = 5
    seed: int = 0
    camera: str = "image_02"
    n_init: int = 15
    weights: str | None = None

    def key(self) -> dict[str, Any]:
        return asdict(self)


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


def run_name(run: int) -> str:
    return f"{run:03d}"


def setting_label(init: str, pp_prior: bool) -> str:
    """The paper's row name for a setting."""
    return f"{'full' if pp_prior else 'no ppp'}, {'GT' if init == 'gt' else 'COLMAP'} init"


# ---------------------------------------------------------------------------- initialization cache
def cached_initialization(settings: ProtocolSettings, out: Path, progress: bool = True) -> Calibration:
    """SfM camera + motion-based extrinsic, computed once and kept in out/initialization/."""
    from camlidar.data.drive import open_dataset
    from camlidar.init.initialize import initialize, write_outputs

    path = out / "initialization" / "initial.yaml"
    if path.is_file():
        return Calibration.load(path).require_complete(str(path))
    drive = open_dataset(settings.dataset, camera=settings.camera)
    res = initialize(drive, n_init=settings.n_init, progress=progress)
    write_outputs(res, out / "initialization", force=True)
    return Calibration.load(path).require_complete(str(path))


def extrinsic_uncertainty(settings: ProtocolSettings, out: Path) -> tuple[float, float] | None:
    """How far the runs' initial extrinsic may be off, as ``camlidar calibrate`` judges it: it
    picks the first cascade stage the same way (the motion initialization's own report, or the
    noise range of ``noise:DEG,M``)."""
    from camlidar.pipeline import init_uncertainty

    kind, deg, m = parse_extrinsic(settings.extrinsic)
    if kind == "noise":
        return (deg, m)
    report = out / "initialization" / "initialize.json"
    return init_uncertainty(json.loads(report.read_text(encoding="utf-8"))) if report.is_file() else None


def initial_guess(run: int, seed: int, settings: ProtocolSettings, gt: Calibration,
                  cached: Calibration | None) -> Calibration:
    """The run's noisy initial calibration (deterministic in ``seed``)."""
    from camlidar.matching.samples import perturb_intrinsics, random_extrinsic_error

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
_WORKER: dict[str, Any] = {}


def _worker_init(dataset: str, camera: str, frames: list[int], weights: str | None, device: str,
                 threads: int | None) -> None:
    """Load the cascade and the frames once per worker process."""
    import torch

    from camlidar.data.drive import open_dataset
    from camlidar.matching.infer import load_cascade
    from camlidar.pipeline import _weight_paths, make_predictor, stage_intrinsic_fractions, stage_ranges

    if threads:
        torch.set_num_threads(threads)
    drive = open_dataset(dataset, camera=camera)
    stages = load_cascade(_weight_paths(weights), device=device)
    _WORKER.update(
        predictor=make_predictor(stages, device=device),
        ranges=stage_ranges(stages),
        intrinsics=stage_intrinsic_fractions(stages),
        images=[drive[i].load_image() for i in frames],
        scans=[drive[i].load_scan()[:, :3].astype(np.float64) for i in frames],
        stages=[s.path.name for s in stages],
    )


def _do_run(job: dict[str, Any]) -> dict[str, Any]:
    """One calibration run; its folder appears complete or not at all."""
    from camlidar.metrics import calibration_errors
    from camlidar.pipeline import RefineConfig, calibration_params, refine

    t0 = time.perf_counter()
    init: Calibration = job["init"]
    gt: Calibration = job["gt"]
    cfg = RefineConfig(n_total=job["iterations"], n_intr=min(job["intrinsic_iterations"], job["iterations"]),
                       seed=job["seed"])
    if not job["pp_prior"]:
        cfg.pp_prior_sigma_px = None
    ref = refine(_WORKER["images"], _WORKER["scans"], init, _WORKER["predictor"], _WORKER["ranges"], cfg,
                 init_uncertainty=job.get("init_uncertainty"), stage_intrinsics=_WORKER["intrinsics"])
    final = Calibration(ref.calibration.camera, ref.calibration.T_cam_lidar)
    seconds = time.perf_counter() - t0
    record = {
        "run": job["run"],
        "seed": job["seed"],
        "initial": calibration_params(init),
        "final": calibration_params(final),
        "initial_errors": calibration_errors(gt, init),
        "errors": calibration_errors(gt, final),
        "seconds": seconds,
        "iterations": len(ref.iterations),
        "warnings": ref.warnings,
        "stages": _WORKER["stages"],
    }
    final.extras = {"camlidar_protocol": {"run": job["run"], "seed": job["seed"], "iterations": len(ref.iterations)}}
    runs_dir = Path(job["runs_dir"])
    tmp = Path(tempfile.mkdtemp(prefix=f".{run_name(job['run'])}.partial-", dir=runs_dir))
    try:
        final.save(tmp / "calibration.yaml")
        init.save(tmp / "initial.yaml")
        atomic_write_text(tmp / "run.json", json.dumps(_jsonable(record), indent=2))
        dest = runs_dir / run_name(job["run"])
        if dest.exists():  # an incomplete leftover (no calibration.yaml): replace it
            shutil.rmtree(dest)
        os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return record




# ---------------------------------------------------------------------------- results
def finished_runs(runs_dir: Path) -> list[int]:
    """Run numbers whose folder holds a calibration.yaml."""
    out = []
    if runs_dir.is_dir():
        for d in runs_dir.iterdir():
            if d.is_dir() and d.name.isdigit() and (d / "calibration.yaml").is_file():
                out.append(int(d.name))
    return sorted(out)


def load_records(runs_dir: Path, gt: Calibration) -> list[dict[str, Any]]:
    """Every finished run's record, in run order (from run.json; errors recomputed if it is missing)."""
    from camlidar.metrics import calibration_errors
    from camlidar.pipeline import calibration_params

    records = []
    for r in finished_runs(runs_dir):
        d = runs_dir / run_name(r)
        if (d / "run.json").is_file():
            rec = json.loads((d / "run.json").read_text(encoding="utf-8"))
        else:
            final = Calibration.load(d / "calibration.yaml")
            rec = {"run": r, "seed": None, "initial": {}, "final": calibration_params(final),
                   "errors": calibration_errors(gt, final), "seconds": None}
        records.append(rec)
    return records


def csv_columns() -> list[str]:
    return (["run", "seed"] + [f"init_{p}" for p in PARAM_COLUMNS] + [f"final_{p}" for p in PARAM_COLUMNS]
            + [f"init_{e}" for e in ERROR_COLUMNS] + list(ERROR_COLUMNS) + ["seconds"])


def runs_csv(records: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(csv_columns())

    def fmt(v: Any) -> str:
        if v is None:
            return ""
        if isinstance(v, float):
            return "inf" if math.isinf(v) else f"{v:.9g}"
        return str(v)

    for rec in records:
        ie = rec.get("initial_errors") or {}
        row = [rec["run"], rec.get("seed")]
        row += [rec.get("initial", {}).get(p) for p in PARAM_COLUMNS]
        row += [rec.get("final", {}).get(p) for p in PARAM_COLUMNS]
        row += [_num(ie.get(e)) for e in ERROR_COLUMNS]
        row += [_num(rec["errors"].get(e)) for e in ERROR_COLUMNS]
        row += [rec.get("seconds")]
        w.writerow([fmt(v) for v in row])
    return buf.getvalue()


def _num(v: Any) -> float | None:
    # run.json stores inf (a folded estimated lens) as null
    return math.inf if v is None else float(v)


def error_summary(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean and std (ddof 0, as over a full set of runs) of each error; non-finite values counted apart."""
    out = {}
    for e in ERROR_COLUMNS:
        v = np.array([_num(r["errors"].get(e)) for r in records], dtype=np.float64)
        fin = v[np.isfinite(v)]
        out[e] = {"mean": float(fin.mean()) if fin.size else math.nan,
                  "std": float(fin.std()) if fin.size else math.nan,
                  "median": float(np.median(fin)) if fin.size else math.nan,
                  "non_finite": int(v.size - fin.size)}
    return out


def table_markdown(records: Sequence[dict[str, Any]], settings: ProtocolSettings) -> str:
    """Table I of the paper: this protocol's row beside the paper's rows."""
    s = error_summary(records)
    label = setting_label(settings.init, settings.pp_prior)
    kind, deg, m = parse_extrinsic(settings.extrinsic)
    ext = "motion-based initialization" if kind == "motion" else f"ground truth ± {deg:g}° / ± {m:g} m per axis"

    def cell(e: str, digits: int) -> str:
        x = s[e]
        txt = f"{x['mean']:.{digits}f} ± {x['std']:.{digits}f}"
        return txt + (f" ({x['non_finite']} non-finite)" if x["non_finite"] else "")

    lines = [
        f"# Calibration protocol: {label}",
        "",
        f"{len(records)} runs on `{settings.dataset}` (ground truth `{settings.ground_truth}`); initial intrinsics: "
        f"{'ground truth' if settings.init == 'gt' else 'SfM'} with ±{100 * settings.intr_noise:g} % uniform noise "
        f"on each; initial extrinsic: {ext}; principal-point prior: {'on' if settings.pp_prior else 'off'}; "
        f"{settings.iterations} iterations ({min(settings.intrinsic_iterations, settings.iterations)} with free "
        f"intrinsics); frames {settings.frames}. Mean ± std over runs.",
        "",
        "| Method | Transl. [cm] | Rot. [°] | Reproj. [px] |",
        "|---|---|---|---|",
        f"| **this run: {label}** ({len(records)} runs) | {cell('translation_cm', 2)} | {cell('rotation_deg', 3)} | "
        f"{cell('reprojection_px', 2)} |",
    ]
    init_recs = [{"errors": r["initial_errors"]} for r in records if r.get("initial_errors")]
    if init_recs:
        si = error_summary(init_recs)
        lines.append(f"| initial guesses of these runs | {si['translation_cm']['mean']:.2f} ± "
                     f"{si['translation_cm']['std']:.2f} | {si['rotation_deg']['mean']:.3f} ± "
                     f"{si['rotation_deg']['std']:.3f} | {si['reprojection_px']['mean']:.2f} ± "
                     f"{si['reprojection_px']['std']:.2f} |")
    for name, (t, r, p) in PAPER_TABLE.items():
        mark = " ← same setting" if name == label else ""
        lines.append(f"| paper: {name}{mark} | {t[0]:.2f} ± {t[1]:.2f} | {r[0]:.3f} ± {r[1]:.3f} | "
                     f"{p[0]:.2f} ± {p[1]:.2f} |")
    secs = [r["seconds"] for r in records if r.get("seconds") is not None]
    lines += ["", "Paper: KITTI raw right camera of sequence 00, 100 runs (Table I); MDPCalib 2.94 cm / 0.14°.",
              f"Median seconds per run: {np.median(secs):.1f}." if secs else ""]
    return "\n".join(lines).rstrip() + "\n"


def plot_errors(records: Sequence[dict[str, Any]], path: Path, title: str) -> None:
    """Histograms of the three errors (PNG, written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    labels = {"translation_cm": "translation error [cm]", "rotation_deg": "rotation error [°]",
              "reprojection_px": "re-projection error [px]"}
    for ax, e in zip(axes, ERROR_COLUMNS):
        v = np.array([_num(r["errors"].get(e)) for r in records], dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=max(5, min(30, v.size)), color="#3b6ea8", edgecolor="white")
            ax.axvline(float(np.mean(v)), color="#c0392b", lw=1.5, label=f"mean {np.mean(v):.3g}")
            ax.legend(fontsize=8)
        ax.set_xlabel(labels[e])
        ax.set_ylabel("runs")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def write_summaries(out: Path, records: Sequence[dict[str, Any]], settings: ProtocolSettings) -> None:
    atomic_write_text(out / "runs.csv", runs_csv(records))
    if records:
        atomic_write_text(out / "table.md", table_markdown(records, settings))
        plot_errors(records, out / "errors.png",
                    f"{setting_label(settings.init, settings.pp_prior)}: {len(records)} runs")


# ---------------------------------------------------------------------------- the protocol
def run_protocol(
    dataset: str | Path,
    ground_truth: str | Path,
    out: str | Path,
    *,
    runs: int = 100,
    intr_noise: float = 0.10,
    init: str = "gt",
    extrinsic: str = "motion",
    pp_prior: bool = True,
    workers: int = 1,
    frames: Sequence[int] | None = None,
    n_frames: int = 12,
    iterations: int = 11,
    intrinsic_iterations: int = 5,
    seed: int = 0,
    camera: str = "image_02",
    weights: str | Path | None = None,
    device: str = "cpu",
    threads: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) ``runs`` calibrations; returns {"done": [...], "new": [...], "summary": ...}.

    ``ground_truth``: a calibration.yaml or a spec such as ``kitti:DAY_DIR:image_02``; it sets
    the noise centre for ``init="gt"`` and measures the errors, nothing else. ``force``
    discards earlier runs made with other settings (otherwise that is an error).
    """
    from rich.console import Console
    from rich.progress import Progress

    from camlidar.data.drive import open_dataset
    from camlidar.data.kitti import load_ground_truth
    from camlidar.pipeline import select_frames

    if runs < 1:
        raise CamlidarError(f"--runs must be at least 1, got {runs}")
    if workers < 1:
        raise CamlidarError(f"--workers must be at least 1, got {workers}")
    if init not in ("gt", "sfm"):
        raise CamlidarError(f"--init must be 'gt' or 'sfm', got '{init}'")
    if not (0 <= intr_noise < 1):
        raise CamlidarError(f"--intr-noise must be in [0, 1), got {intr_noise}")
    if iterations < 1:
        raise CamlidarError(f"--iterations must be at least 1, got {iterations}")
    parse_extrinsic(extrinsic)
    out = Path(out)
    gt = load_ground_truth(ground_truth).require_complete(str(ground_truth))
    drive = open_dataset(dataset, camera=camera)
    if (gt.camera.width, gt.camera.height) != drive.image_size():
        raise CamlidarError(f"ground truth camera is {gt.camera.width}x{gt.camera.height} but the images of "
                            f"{drive.root} are {drive.image_size()[0]}x{drive.image_size()[1]}")
    idx = list(frames) if frames is not None else select_frames(len(drive), n_frames)
    for i in idx:
        if not 0 <= i < len(drive):
            raise CamlidarError(f"--frames: frame {i} is outside the drive (0..{len(drive) - 1})")
    settings = ProtocolSettings(
        dataset=str(dataset), ground_truth=str(ground_truth), intr_noise=float(intr_noise), init=init,
        extrinsic=extrinsic.strip().lower(), pp_prior=pp_prior, frames=idx, iterations=iterations,
        intrinsic_iterations=intrinsic_iterations, seed=seed, camera=camera,
        weights=None if weights is None else str(weights),
    )
    runs_dir = out / "runs"
    settings_path = out / "protocol.json"
    if settings_path.is_file():
        old = json.loads(settings_path.read_text(encoding="utf-8"))
        if old != _jsonable(settings.key()):
            if not force:
                diff = sorted(k for k in settings.key() if old.get(k) != _jsonable(settings.key())[k])
                raise CamlidarError(f"{out}: holds runs made with other settings ({', '.join(diff)}); "
                                    "use another --out or --force to discard them")
            shutil.rmtree(runs_dir, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir.mkdir(exist_ok=True)
    for leftover in runs_dir.glob(".*.partial-*"):  # from an interrupted run
        shutil.rmtree(leftover, ignore_errors=True)
    atomic_write_text(settings_path, json.dumps(_jsonable(settings.key()), indent=2))

    console = Console(stderr=True, quiet=not progress)
    cached = None
    if init == "sfm" or parse_extrinsic(extrinsic)[0] == "motion":
        cached = cached_initialization(settings, out, progress)
    done = set(finished_runs(runs_dir))
    todo = [r for r in range(1, runs + 1) if r not in done]
    uncertainty = extrinsic_uncertainty(settings, out)
    jobs = []
    for r in todo:
        s = seed + r
        jobs.append({"run": r, "seed": s, "init": initial_guess(r, s, settings, gt, cached), "gt": gt,
                     "init_uncertainty": uncertainty,
                     "iterations": iterations, "intrinsic_iterations": intrinsic_iterations, "pp_prior": pp_prior,
                     "runs_dir": str(runs_dir)})
    init_args = (str(dataset), camera, idx, None if weights is None else str(weights), device, threads)
    new: list[int] = []
    if jobs:
        with Progress(console=console, transient=True) as bar:
            task = bar.add_task(f"protocol: {len(jobs)} runs ({len(done)} done before)", total=len(jobs))
            if workers == 1:
                _worker_init(*init_args)
                for job in jobs:
                    new.append(_do_run(job)["run"])
                    bar.advance(task)
            else:
                import multiprocessing as mp
                from concurrent.futures import ProcessPoolExecutor, as_completed

                # spawn: torch and Embree state are not fork-safe
                with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                         initargs=init_args) as pool:
                    futures = [pool.submit(_do_run, job) for job in jobs]
                    for fut in as_completed(futures):
                        new.append(fut.result()["run"])
                        bar.advance(task)
    records = [r for r in load_records(runs_dir, gt) if r["run"] <= runs]
    write_summaries(out, records, settings)
    return {"done": sorted(done), "new": sorted(new), "summary": error_summary(records), "out": str(out)}
