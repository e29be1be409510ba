"""The protocol's results: the finished runs' records, runs.csv, table.md (Table I) and errors.png.

A finished run is the folder ``DIR/runs/NNN/`` with its calibration.yaml and run.json
(:mod:`camlidar.evaluation.protocol` writes them); everything here is rebuilt from those
folders, so a resumed protocol's summaries cover all its runs.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from camlidar import params
from camlidar.data.calibration import Calibration, atomic_write_bytes, atomic_write_text
from camlidar.metrics import calibration_errors
from camlidar.refinement import calibration_params

if TYPE_CHECKING:
    from camlidar.evaluation.protocol import ProtocolSettings

PARAM_COLUMNS = params.ALL
ERROR_COLUMNS = ("translation_cm", "rotation_deg", "reprojection_px")
# Where the result draws the LiDAR points against the truth (median px, metrics.points_px): not
# in the paper's table; blank for runs recorded before it was kept.
POINTS_COLUMN = "points_px"

# Table I of the paper: (translation cm, rotation deg, re-projection px), mean and std over 100 runs.
PAPER_TABLE = {
    "full, GT init": ((2.27, 0.09), (0.106, 0.019), (1.14, 0.24)),
    "full, COLMAP init": ((2.34, 0.12), (0.108, 0.028), (1.25, 0.38)),
    "no ppp, GT init": ((2.48, 0.24), (0.241, 0.117), (4.11, 1.84)),
}


def run_name(run: int) -> str:
    return f"{run:03d}"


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
            + [f"init_{e}" for e in ERROR_COLUMNS] + list(ERROR_COLUMNS) + [f"init_{POINTS_COLUMN}", POINTS_COLUMN]
            + ["seconds"])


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
        row += [ie.get(POINTS_COLUMN), rec["errors"].get(POINTS_COLUMN)]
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
    label = settings.label

    def cell(e: str, digits: int) -> str:
        x = s[e]
        txt = f"{x['mean']:.{digits}f} ± {x['std']:.{digits}f}"
        return txt + (f" ({x['non_finite']} non-finite)" if x["non_finite"] else "")

    lines = [
        f"# Calibration protocol: {label}",
        "",
        f"{len(records)} runs on `{settings.dataset}` (ground truth `{settings.ground_truth}`); initial intrinsics: "
        f"{'ground truth' if settings.init == 'gt' else 'SfM'} with ±{100 * settings.intr_noise:g} % uniform noise "
        f"on each; initial extrinsic: {settings.extrinsic_text}; "
        f"principal-point prior: {'on' if settings.pp_prior else 'off'}; "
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
    points = [r["errors"][POINTS_COLUMN] for r in records if r["errors"].get(POINTS_COLUMN) is not None]
    if points:
        lines += ["", f"Where the results draw the LiDAR points against the truth (median over each run's points, "
                      f"px): {np.median(points):.2f} over {len(points)} runs (mean {np.mean(points):.2f}, "
                      f"90th percentile {np.percentile(points, 90):.2f})."]
    secs = [r["seconds"] for r in records if r.get("seconds") is not None]
    lines += ["", "Paper: KITTI raw right camera of sequence 00, 100 runs (Table I); MDPCalib 2.94 cm / 0.14°.",
              f"Median seconds per run: {np.median(secs):.1f}." if secs else ""]
    return "\n".join(lines).rstrip() + "\n"


def plot_errors(records: Sequence[dict[str, Any]], path: Path, title: str) -> None:
    """Histograms of the three errors (PNG, written atomically)."""
    import matplotlib  # deferred: ~0.5 s to import, for this one figure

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
        plot_errors(records, out / "errors.png", f"{settings.label}: {len(records)} runs")
