"""The report's matplotlib figures: valid PNGs of the size asked for, drawing the numbers they are given.

Each plot function returns PNG bytes; the tests also catch the figure on its way to
:func:`camlidar.report.plots.figure_to_png` to check what was drawn (axis limits, bars,
lines, legend), not only that something was.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from camlidar.report import plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def decode(png: bytes) -> np.ndarray:
    assert png.startswith(PNG_MAGIC)
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions hand to figure_to_png, in order (already closed)."""
    figures = []
    original = plots.figure_to_png

    def keep(fig):
        figures.append(fig)
        return original(fig)

    monkeypatch.setattr(plots, "figure_to_png", keep)
    return figures


def _legend_texts(ax_or_fig) -> list[str]:
    legends = ax_or_fig.legends if hasattr(ax_or_fig, "legends") else [ax_or_fig.get_legend()]
    return [t.get_text() for lg in legends if lg is not None for t in lg.get_texts()]


def _panels(n: int, fixed_truth: bool = False) -> list[plots.SeriesPanel]:
    its = [0.0, 1.0, 2.0, 3.0]
    return [plots.SeriesPanel(f"p{k}", "px", its, [10.0 + k, 12.0 + k, 12.5 + k, 12.6 + k], sigma=0.2,
                              truth=12.7 + k if fixed_truth else None) for k in range(n)]


# ---------------------------------------------------------------------- residual histogram
def test_histogram_png_has_the_figure_size_and_counts_every_residual(drawn):
    rng = np.random.default_rng(0)
    r = np.concatenate([np.abs(rng.normal(0, 1.0, 900)), rng.uniform(3.5, 8.0, 100)])
    png = plots.residual_histogram(r, np.arange(r.size) < 900, threshold_px=3.0)
    h, w = decode(png).shape[:2]
    # figsize (6.0, 3.6) in at DPI 80 = 480 x 288 px before the tight bounding box trims or adds margins.
    assert 0.8 * 480 <= w <= 1.2 * 480 and 0.8 * 288 <= h <= 1.2 * 288
    (ax,) = drawn[0].axes
    heights = [p.get_height() for p in ax.patches]
    assert sum(heights) == pytest.approx(1000)  # stacked: every residual once, in one bin or the last
    assert _legend_texts(ax) == ["inliers (900)", "outliers (100)"]


def test_histogram_clips_wild_outliers_to_five_times_the_threshold(drawn):
    r = np.r_[np.linspace(0.0, 2.0, 500), np.full(20, 500.0)]  # 4 % wild outliers: the 99th percentile is 500
    plots.residual_histogram(r, r < 3.0, threshold_px=3.0)
    (ax,) = drawn[0].axes
    assert ax.get_xlim()[1] < 5.0 * 3.0 * 1.1  # not 500: the inliers stay readable
    box = " ".join(t.get_text() for t in ax.texts)
    assert "last bin: also 20 residuals > 15.0 px" in box and "inlier threshold 3 px" in box


def test_histogram_without_residuals_says_so(drawn):
    for r in (np.zeros(0), np.full(5, np.nan)):  # nothing, or only unused correspondences
        decode(plots.residual_histogram(r, np.ones(r.size, bool)))
    for fig in drawn:
        (ax,) = fig.axes
        assert [t.get_text() for t in ax.texts] == ["no residuals"] and not ax.axison


# ---------------------------------------------------------------------- convergence grid
def test_convergence_grid_draws_each_parameters_values_with_its_band_and_truth(drawn):
    panels = _panels(7, fixed_truth=True)
    png = plots.convergence_grid(panels, [False, True, True], ncols=5)
    decode(png)
    fig = drawn[0]
    shown = [ax for ax in fig.axes if ax.axison]
    assert len(fig.axes) == 10 and len(shown) == 7  # 2 rows of 5; the 3 spare axes hidden
    ax = shown[3]
    assert ax.get_title(loc="left") == "p3 [px]"
    x, y = ax.lines[-2].get_data()  # the estimate's line (then the initial guess's marker)
    np.testing.assert_allclose(x, [0, 1, 2, 3])
    np.testing.assert_allclose(y, [13.0, 15.0, 15.5, 15.6])
    assert any(np.allclose(line.get_ydata(), 15.7) for line in ax.lines)  # the dashed truth line
    band = [p for p in ax.patches if np.ptp(p.get_path().vertices[:, 1]) > 0 and p.get_alpha() == 0.15]
    ys = np.concatenate([p.get_transform().transform(p.get_path().vertices) for p in band])
    ys = ax.transData.inverted().transform(ys)[:, 1]
    assert ys.min() == pytest.approx(15.6 - 0.2) and ys.max() == pytest.approx(15.6 + 0.2)
    shaded = [p for p in ax.patches if p.get_facecolor()[:3] == pytest.approx(cv_rgb(plots.COLOR_FIXED))]
    assert len(shaded) == 2  # iterations 2 and 3 had the intrinsics fixed
    assert "intrinsics fixed (extrinsic only)" in _legend_texts(fig) and "ground truth" in _legend_texts(fig)


def cv_rgb(hex_colour: str) -> tuple[float, float, float]:
    h = hex_colour.lstrip("#")
    return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))


def test_convergence_grid_grows_with_its_panels_and_names_only_what_it_draws(drawn):
    wide = decode(plots.convergence_grid(_panels(15), [False] * 3, ncols=5))
    tall = decode(plots.convergence_grid(_panels(15), [False] * 3, ncols=3))
    # 3.25 in per column, 2.1 in per row at DPI 80: 5 x 3 panels vs 3 x 5.
    assert wide.shape[1] > 1.4 * tall.shape[1] and tall.shape[0] > 1.4 * wide.shape[0]
    assert abs(wide.shape[1] - 5 * 3.25 * plots.DPI) < 0.15 * 5 * 3.25 * plots.DPI
    for fig in drawn:
        texts = _legend_texts(fig)
        assert "intrinsics fixed (extrinsic only)" not in texts and "ground truth" not in texts


def test_convergence_grid_of_no_panels_is_still_a_picture(drawn):
    decode(plots.convergence_grid([], []))
    assert not any(ax.axison for ax in drawn[0].axes)


# ---------------------------------------------------------------------- cost and counts
def test_cost_and_counts_bars_are_the_counts_and_a_wide_cost_range_is_logarithmic(drawn):
    its = [1, 2, 3, 4]
    n, m = [5000.0, 4800.0, 4700.0, 4650.0], [2500.0, 3100.0, 3500.0, 3600.0]
    decode(plots.cost_and_counts(its, [9000.0, 800.0, 300.0, 200.0], [1000.0, 400.0, 210.0, 190.0], n, m,
                                 [False, False, True, True]))
    decode(plots.cost_and_counts(its, [300.0, 250.0, 220.0, 210.0], [260.0, 230.0, 215.0, 205.0], n, m, [False] * 4))
    wide, narrow = drawn
    assert wide.axes[0].get_yscale() == "log" and narrow.axes[0].get_yscale() == "linear"  # 9000/190 > 20
    counts = wide.axes[1]
    bars = [p for p in counts.patches if p.get_width() == pytest.approx(0.7)]
    assert sorted(p.get_height() for p in bars) == sorted(n + m)
    assert counts.get_ylim()[1] == pytest.approx(1.25 * 5000.0)
    np.testing.assert_allclose(counts.get_xticks(), its)


def test_cost_and_counts_tolerates_missing_costs(drawn):
    nan = float("nan")
    decode(plots.cost_and_counts([1, 2], [nan, 120.0], [nan, 100.0], [300.0, 280.0], [200.0, 210.0], [False, True]))
    assert drawn[0].axes[0].get_yscale() == "linear"


def test_no_figure_is_left_open():
    import matplotlib.pyplot as plt  # after the plot module chose its backend

    plots.residual_histogram(np.ones(3), np.ones(3, bool))
    before = set(plt.get_fignums())
    plots.residual_histogram(np.ones(10), np.ones(10, bool), 3.0)
    plots.convergence_grid(_panels(2), [False])
    plots.cost_and_counts([1], [2.0], [1.0], [10.0], [5.0], [False])
    assert set(plt.get_fignums()) == before
