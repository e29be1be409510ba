"""Matplotlib figures of the calibration report, returned as PNG bytes.

Every function here takes plain numbers (already in report units: px, deg, cm) and
returns the PNG bytes of one figure. The Agg backend is used explicitly (no display
needed) and the DPI is kept small so that the embedded page stays a few MB.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

DPI = 80

# Colours shared with the HTML page (see html.py) so that figures and tables agree.
COLOR_INITIAL = "#8c8c8c"
COLOR_FINAL = "#1f6fb4"
COLOR_INLIER = "#2a9d5b"
COLOR_OUTLIER = "#d1495b"
COLOR_GT = "#e08a00"
COLOR_FIXED = "#e6e6e6"


def _pyplot():
    # Imported lazily: matplotlib costs ~0.5 s to import and only the report needs it.
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "font.size": 9,
            "axes.titlesize": 10,
            "axes.labelsize": 9,
            "axes.spines.top": False,
            "axes.spines.right": False,
            "axes.grid": True,
            "grid.alpha": 0.3,
            "legend.fontsize": 8,
            "legend.frameon": False,
        }
    )
    return plt


def figure_to_png(fig) -> bytes:
    """Render a matplotlib figure to PNG bytes and close it (no leaked figures)."""
    plt = _pyplot()
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight", facecolor="white")
    finally:
        plt.close(fig)
    return buf.getvalue()


def residual_histogram(residuals_px: np.ndarray, inliers: np.ndarray, threshold_px: float | None = None) -> bytes:
    """Histogram of final pixel residual norms, inliers and outliers stacked.

    The x axis ends at the 99th percentile, clamped to [3, 5] x the inlier threshold when one
    is given; larger residuals are gathered in the last bin so that a few wild outliers do
    not squash the inliers into one bar.
    """
    plt = _pyplot()
    r = np.asarray(residuals_px, dtype=np.float64).ravel()
    inl = np.asarray(inliers, dtype=bool).ravel()
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    finite = np.isfinite(r)
    r, inl = r[finite], inl[finite]
    if r.size == 0:
        ax.text(0.5, 0.5, "no residuals", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return figure_to_png(fig)
    hi = float(np.percentile(r, 99.0))
    if threshold_px is not None and np.isfinite(threshold_px) and threshold_px > 0:
        # Show the inliers in detail: up to 5x the threshold, the rest is gathered in the last bin.
        hi = min(hi, 5.0 * float(threshold_px)) if hi > 3.0 * threshold_px else max(hi, 3.0 * float(threshold_px))
    hi = max(hi, 1e-6)
    clipped = np.minimum(r, hi)
    bins = np.linspace(0.0, hi * 1.0001, 51)
    ax.hist(
        [clipped[inl], clipped[~inl]],
        bins=bins,
        stacked=True,
        color=[COLOR_INLIER, COLOR_OUTLIER],
        label=[f"inliers ({int(inl.sum())})", f"outliers ({int((~inl).sum())})"],
    )
    lines = []
    if inl.any():
        med = float(np.median(r[inl]))
        p90 = float(np.percentile(r[inl], 90.0))
        ax.axvline(med, color="black", lw=1, ls="--")
        lines.append(f"inlier median {med:.2f} px (dashed)")
        lines.append(f"inlier 90th percentile {p90:.2f} px")
    if threshold_px is not None and np.isfinite(threshold_px):
        ax.axvline(float(threshold_px), color=COLOR_OUTLIER, lw=1, ls=":")
        lines.append(f"inlier threshold {threshold_px:g} px (dotted)")
    n_over = int((r > hi).sum())
    if n_over:
        lines.append(f"last bin: also {n_over} residuals > {hi:.1f} px")
    if lines:
        ax.text(
            0.98,
            0.72,
            "\n".join(lines),
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=8,
            bbox={"facecolor": "white", "edgecolor": "#cccccc", "boxstyle": "round,pad=0.4"},
        )
    ax.set_xlabel("residual norm [px]")
    ax.set_ylabel("correspondences")
    ax.set_title("Final residuals of the joint solve")
    ax.legend(loc="upper right")
    return figure_to_png(fig)


@dataclass
class SeriesPanel:
    """One small-multiple panel: a parameter's value after each iteration.

    ``values[0]`` is the initial guess (iteration 0); ``values[i]`` is the value after
    iteration ``iterations[i]``. ``sigma`` draws a band around the final value;
    ``truth`` a dashed reference line (demo / evaluation only).
    """

    title: str
    unit: str
    iterations: Sequence[float]
    values: Sequence[float]
    sigma: float | None = None
    truth: float | None = None


def convergence_grid(panels: Sequence[SeriesPanel], fixed_intrinsics: Sequence[bool], ncols: int = 5) -> bytes:
    """Small multiples of parameter convergence.

    ``fixed_intrinsics[i]`` is True when the intrinsics were held fixed during iteration
    ``i + 1``; those iterations are shaded grey in every panel so the reader can see where
    only the extrinsic moved.
    """
    plt = _pyplot()
    n = max(len(panels), 1)
    nrows = (n + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.25 * ncols, 2.1 * nrows), squeeze=False)
    fixed = list(fixed_intrinsics)
    for k, ax in enumerate(axes.ravel()):
        if k >= len(panels):
            ax.set_axis_off()
            continue
        p = panels[k]
        x = np.asarray(p.iterations, dtype=np.float64)
        y = np.asarray(p.values, dtype=np.float64)
        for i, is_fixed in enumerate(fixed):
            if is_fixed:
                # Iteration i+1 goes from x=i to x=i+1 on the plot.
                ax.axvspan(i + 0.0, i + 1.0, color=COLOR_FIXED, lw=0, zorder=0)
        if y.size and np.isfinite(y[-1]) and p.sigma is not None and np.isfinite(p.sigma) and p.sigma > 0:
            ax.axhspan(y[-1] - p.sigma, y[-1] + p.sigma, color=COLOR_FINAL, alpha=0.15, lw=0, zorder=1)
        if p.truth is not None and np.isfinite(p.truth):
            ax.axhline(p.truth, color=COLOR_GT, ls="--", lw=1.2, zorder=2)
        ax.plot(x, y, "-o", color=COLOR_FINAL, ms=2.8, lw=1.3, zorder=3)
        if y.size:
            ax.plot(x[:1], y[:1], "o", color=COLOR_INITIAL, ms=4, zorder=4)
        ax.set_title(f"{p.title} [{p.unit}]" if p.unit else p.title, loc="left")
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        ax.tick_params(labelsize=7.5)
        if x.size:
            ax.set_xlim(x.min() - 0.3, x.max() + 0.3)
        if x.size and x.max() <= 20:
            ax.set_xticks(np.arange(int(x.min()), int(x.max()) + 1, 2 if x.max() > 10 else 1))
    for ax in axes[-1]:
        if ax.axison:
            ax.set_xlabel("iteration", fontsize=8)
    # A figure-level legend explains the shading once rather than in every panel.
    from matplotlib.patches import Patch

    handles = [
        plt.Line2D([], [], color=COLOR_FINAL, marker="o", ms=3, label="estimate after iteration"),
        plt.Line2D([], [], color=COLOR_INITIAL, marker="o", ls="", ms=4, label="initial guess (iteration 0)"),
        Patch(color=COLOR_FINAL, alpha=0.15, label="final value ± 1σ"),
    ]
    if any(fixed):
        handles.append(Patch(color=COLOR_FIXED, label="intrinsics fixed (extrinsic only)"))
    if any(p.truth is not None for p in panels):
        handles.append(plt.Line2D([], [], color=COLOR_GT, ls="--", label="ground truth"))
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), bbox_to_anchor=(0.5, 1.0 + 0.06 / nrows))
    fig.tight_layout(h_pad=0.8, w_pad=0.6)
    return figure_to_png(fig)


def cost_and_counts(
    iterations: Sequence[int],
    cost_initial: Sequence[float],
    cost_final: Sequence[float],
    correspondences: Sequence[float],
    inliers: Sequence[float],
    fixed_intrinsics: Sequence[bool],
) -> bytes:
    """Two panels: robust cost before/after each iteration's solve, and correspondence counts."""
    plt = _pyplot()
    it = np.asarray(iterations, dtype=np.float64)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9.0, 3.6))
    for ax in (ax0, ax1):
        for i, is_fixed in enumerate(fixed_intrinsics):
            if is_fixed:
                ax.axvspan(it[i] - 0.5, it[i] + 0.5, color=COLOR_FIXED, lw=0, zorder=0)
    c0 = np.asarray(cost_initial, dtype=np.float64)
    c1 = np.asarray(cost_final, dtype=np.float64)
    ax0.plot(it, c0, "o--", color=COLOR_INITIAL, ms=3, label="cost before solve")
    ax0.plot(it, c1, "o-", color=COLOR_FINAL, ms=3, label="cost after solve")
    positive = np.concatenate([c0[np.isfinite(c0)], c1[np.isfinite(c1)]])
    if positive.size and positive.min() > 0 and positive.max() / positive.min() > 20:
        ax0.set_yscale("log")
    ax0.set_xlabel("iteration")
    ax0.set_ylabel("robust cost")
    ax0.set_title("Cost per iteration", loc="left")
    ax0.legend()
    n = np.asarray(correspondences, dtype=np.float64)
    m = np.asarray(inliers, dtype=np.float64)
    ax1.bar(it, n, color=COLOR_OUTLIER, alpha=0.35, width=0.7, label="correspondences")
    ax1.bar(it, m, color=COLOR_INLIER, width=0.7, label="inliers")
    ax1.set_xlabel("iteration")
    ax1.set_ylabel("count")
    ax1.set_title("Correspondences per iteration", loc="left")
    top = np.nanmax(n) if n.size and np.isfinite(n).any() else 1.0
    ax1.set_ylim(0, 1.25 * top)  # room for the legend above the bars
    ax1.legend(loc="upper right", ncol=2)
    for ax in (ax0, ax1):
        if it.size and it.max() <= 30:
            ax.set_xticks(it)
    fig.tight_layout()
    return figure_to_png(fig)
