"""The report's page parts besides the tables: header (verdict, warnings, cards), overlays, plots, run."""

from __future__ import annotations

import datetime as _dt
import platform
from typing import Any

import cv2
import numpy as np

from camlidar import __version__, params
from camlidar.report import plots
from camlidar.report.images import depth_legend, encode_jpeg, encode_png, img_tag, overlay_images
from camlidar.report.markup import duration, esc, num, section, sigma_text
from camlidar.report.model import (
    REPORT_UNITS,
    ReportData,
    ReportWarning,
    final_counts,
    fmt_value,
    intrinsics_fixed,
    iteration_states,
    report_sigmas,
    report_values,
)
from camlidar.report.summary import estimate_leaves_out, estimate_text

_VERDICT = {
    "error": ("bad", "Do not use this calibration without checking the problems below"),
    "warning": ("warn", "Calibration finished with warnings — check them below"),
    "info": ("ok", "Calibration finished; no problems detected"),
    None: ("ok", "Calibration finished; no problems detected"),
}


# ---------------------------------------------------------------------- header
def _card(label: str, value: str, sub: str = "") -> str:
    sub_html = f'<div class="sub">{sub}</div>' if sub else ""
    return f'<div class="card"><div class="label">{label}</div><div class="value">{value}</div>{sub_html}</div>'


def _result_cards(data: ReportData) -> list[str]:
    """The final parameters ± 1σ, one card per group."""
    sig = report_sigmas(data.std)
    vals = report_values(data.final.camera, data.final.T_cam_lidar, data.initial.T_cam_lidar)

    def param_card(label: str, names: tuple[str, ...], lead: str = "") -> str:
        rows = "".join(
            f"<tr><th>{k}</th><td>{fmt_value(k, vals[k])}</td><td class='pm'>{sigma_text(k, sig.get(k))}</td></tr>"
            for k in names
        )
        lead_html = f'<div class="value">{lead}</div>' if lead else ""
        return f'<div class="card"><div class="label">{label}</div>{lead_html}<table class="mini">{rows}</table></div>'

    rot_change = float(np.linalg.norm([vals[k] for k in params.ROTATION]))
    return [
        param_card("Intrinsics <span class='unit'>px</span>", params.PINHOLE),
        param_card("Distortion", params.DISTORTION),
        param_card(
            "Rotation: change from the initial guess <span class='unit'>deg</span>",
            params.ROTATION,
            f"{rot_change:.3f}° <span class='unit'>in total</span>",
        ),
        param_card("Translation <span class='unit'>cm</span>", params.TRANSLATION),
    ]


def _quality_cards(data: ReportData, gt_err: dict[str, dict[str, float]]) -> list[str]:
    """Frames and correspondences, residuals, run time and (with ground truth) the errors."""
    n, m = final_counts(data)
    frames_used = data.metadata.get("frames_used")
    n_frames = len(frames_used) if isinstance(frames_used, (list, tuple)) else frames_used
    if n_frames is None:
        n_frames = len(data.frames) or None
    cards = [
        _card(
            "Frames used / inlier correspondences",
            f"{num(n_frames, '{:.0f}')} / {num(m, '{:.0f}')}",
            f"of {num(n, '{:.0f}')} correspondences in the final solve" if n is not None else "",
        )
    ]
    if data.residuals_px.size and data.inliers.any():
        r = data.residuals_px[data.inliers]
        cards.append(
            _card(
                "Inlier residuals: median / 90 % <span class='unit'>px</span>",
                f"{np.median(r):.2f} / {np.percentile(r, 90):.2f}",
                f"{100.0 * (1.0 - data.inliers.mean()):.0f} % outliers",
            )
        )
    motion = data.metadata.get("LiDAR motion") or {}
    if "motion_compensation" in motion:
        per_sweep = (motion.get("motion_per_sweep_m") or {}).get("median")
        cards.append(_card("Scans brought to the image time",
                           "yes" if motion["motion_compensation"] else "no",
                           f"{motion.get('point_times', '')}, {per_sweep:.2f} m per sweep" if per_sweep is not None
                           else str(motion.get("reason", ""))))
    total_s = total_seconds(data)
    if total_s is not None:
        cards.append(_card("Run time", duration(total_s)))
    if "final" in gt_err:
        e, e0 = gt_err["final"], gt_err.get("initial", {})
        rows = "".join(
            f"<tr><th>{label}</th><td>{num(e.get(key), '{:.3g}')} {u}</td>"
            + (f"<td class='pm'>initial {num(e0.get(key), '{:.3g}')}</td>" if e0 else "")
            + "</tr>"
            for key, label, u in (
                ("translation_cm", "translation", "cm"),
                ("rotation_deg", "rotation", "deg"),
                ("reprojection_px", "re-projection", "px"),
                ("points_px", "LiDAR points", "px"),
            )
            if key in e
        )
        cards.append(
            f'<div class="card"><div class="label">Error against ground truth</div><table class="mini">{rows}</table>'
            "</div>"
        )
    return cards


def header(data: ReportData, warns: list[ReportWarning], gt_err: dict[str, dict[str, float]]) -> str:
    """Title, the verdict (coloured by the worst warning), the warnings and the result cards."""
    worst = next((lvl for lvl in ("error", "warning", "info") if any(w.level == lvl for w in warns)), None)
    cls, verdict = _VERDICT[worst]
    n_err = sum(w.level == "error" for w in warns)
    n_warn = sum(w.level == "warning" for w in warns)
    counts = []
    if n_err:
        counts.append(f"{n_err} problem{'s' * (n_err > 1)}")
    if n_warn:
        counts.append(f"{n_warn} warning{'s' * (n_warn > 1)}")
    verdict_html = esc(verdict) + (f' <span class="count">({", ".join(counts)})</span>' if counts else "")
    if data.verdict is not None:
        cls, verdict_html = _trust_banner(data.verdict, counts)
    cards_html = (
        '<div class="cards-title">Final calibration (± 1σ)</div>'
        f'<div class="cards">{"".join(_result_cards(data))}</div>'
        '<div class="cards-title">Data and fit</div>'
        f'<div class="cards">{"".join(_quality_cards(data, gt_err))}</div>'
    )
    cam = data.final.camera
    when = data.metadata.get("date") or _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"""
<header>
  <div class="title-row">
    <div><h1>{esc(data.title)}</h1>
      <div class="subtitle">Dataset <b>{esc(str(data.dataset))}</b> · {esc(str(when))}
      · camera {cam.width}×{cam.height}</div></div>
  </div>
  <div class="verdict {cls}">{verdict_html}</div>
  {warnings_box(warns)}
  {cards_html}
</header>"""


_TRUST = {
    "good": ("ok", "Verdict: good. On frames the fit did not use, the LiDAR contours meet the image edges where "
                   "this calibration puts them"),
    "uncertain": ("warn", "Verdict: uncertain. Check the reasons and the overlays before using this calibration"),
    "failed": ("bad", "Verdict: failed. Do not use this calibration"),
}


def _trust_banner(v: dict, counts: list[str]) -> tuple[str, str]:
    """The banner of a trust verdict: its status, the estimated error and the reasons."""
    cls, text = _TRUST.get(v.get("status"), _TRUST["uncertain"])
    e = v.get("estimated_error") or {}
    est = ""
    if e:
        left_out = estimate_leaves_out(v.get("not_determined"), e)
        est = (f"estimated error {estimate_text(e)} (from {len(v.get('frames', []))} held-out frames"
               + (f"; {left_out}" if left_out else "") + ")")
    reasons = "".join(f"<li>{esc(r)}</li>" for r in v.get("reasons", []))
    html = (esc(text) + (f' <span class="count">({", ".join(counts)})</span>' if counts else "")
            + (f'<div class="count">{esc(est)}</div>' if est else "")
            + (f'<ul class="count">{reasons}</ul>' if reasons else ""))
    return cls, html


def warnings_box(warns: list[ReportWarning]) -> str:
    if not warns:
        return '<div class="warnings"><div class="w ok"><span class="tag">OK</span>No warnings.</div></div>'
    tags = {"error": "PROBLEM", "warning": "WARNING", "info": "NOTE"}
    items = "".join(
        f'<div class="w {w.level}"><span class="tag">{tags[w.level]}</span>{esc(w.text)}</div>' for w in warns
    )
    return f'<div class="warnings" id="warnings">{items}</div>'


# ---------------------------------------------------------------------- overlays
# Layout switch without any script: radio buttons + CSS sibling selectors. "Blink" stacks
# the two overlays in one place and shows the initial one while the pointer is over it,
# which makes a small misalignment much easier to see than two images side by side.
_LAYOUT_SWITCH = """<div class="switch">layout
  <label for="ov-side">side by side</label><label for="ov-stack">stacked</label>
  <label for="ov-blink">blink (hover shows initial)</label></div></div>"""
_LAYOUT_RADIOS = """
<input type="radio" name="ov-layout" id="ov-side" checked><input type="radio" name="ov-layout" id="ov-stack">
<input type="radio" name="ov-layout" id="ov-blink">
<div class="toolbar">"""


def overlays(data: ReportData) -> str:
    if not data.frames:
        return section("overlays", "LiDAR on image", "<p class='note'>No frames were given for overlays.</p>")
    rows = []
    for name, img0, img1, n0, n1 in overlay_images(data):
        rows.append(f"""
<div class="overlay-row">
  <figure class="initial"><figcaption><span class="badge initial">initial</span> {esc(name)}
    <span class="muted">· {n0} points</span></figcaption>{
            img_tag(encode_jpeg(img0), "image/jpeg", f"{name} initial overlay")
        }</figure>
  <figure class="final"><figcaption><span class="badge final">final</span> {esc(name)}
    <span class="muted">· {n1} points</span></figcaption>{
            img_tag(encode_jpeg(img1), "image/jpeg", f"{name} final overlay")
        }</figure>
</div>""")
    md = data.max_depth
    legend = f"""
<div class="legend"><span>depth</span><div class="bar">{
        img_tag(encode_png(depth_legend(md)), "image/png", "depth colour bar")
    }
<div class="ticks">{"".join(f"<span>{md * k / 4:.0f}</span>" for k in range(5))}</div></div><span>m</span></div>"""
    note = (
        "LiDAR points projected with the initial guess and with the final calibration, coloured by depth. With a "
        "good calibration, depth edges (poles, car outlines, building edges) line up with the image edges; "
        "“blink” shows both in one place (the initial one while the pointer is over the image)."
    )
    body = _LAYOUT_RADIOS + legend + _LAYOUT_SWITCH + '<div class="overlay-rows">' + "".join(rows) + "</div>"
    return section("overlays", "LiDAR on image: initial vs final", body, note)


# ---------------------------------------------------------------------- plots
def _convergence(data: ReportData, fixed: list[bool]) -> str:
    title = "Convergence of the parameters"
    if not data.iterations:
        return section("convergence", title, "<p class='note'>No iterations were recorded.</p>")
    states = iteration_states(data)
    t0 = data.initial.T_cam_lidar
    sig = report_sigmas(data.std)
    values = [s.values(t0) for s in states]
    xs = [float(i) for i in range(len(states))]
    gt = data.ground_truth
    vg = report_values(gt.camera, gt.T_cam_lidar, t0) if gt is not None else {}
    titles = {k: f"δ{k}" for k in params.ROTATION}
    panels = [
        plots.SeriesPanel(titles.get(k, k), REPORT_UNITS[k], xs, [v[k] for v in values], sig.get(k), vg.get(k))
        for k in params.ALL
    ]
    conv = plots.convergence_grid(panels, fixed, ncols=5)
    note = (
        "Each parameter after every iteration (iteration 0 = initial guess). Grey background: iterations in "
        "which the intrinsics were held fixed and only the extrinsic was solved. Blue band: final value ± 1σ."
    )
    return section("convergence", title, '<div class="plot">' + img_tag(conv, "image/png", "parameter convergence")
                   + "</div>", note)


def figures(data: ReportData) -> str:
    """The convergence small multiples, the residual histogram and the cost and counts per iteration."""
    fixed = [intrinsics_fixed(rec.free) for rec in data.iterations]
    hist = plots.residual_histogram(data.residuals_px, data.inliers, data.inlier_threshold_px)
    blocks = ['<div class="plot">' + img_tag(hist, "image/png", "residual histogram") + "</div>"]
    if data.iterations:
        recs = data.iterations
        cc = plots.cost_and_counts(
            [int(r.iteration) for r in recs],
            [float(r.cost_initial) for r in recs],
            [float(r.cost_final) for r in recs],
            [float(r.correspondences) for r in recs],
            [float(r.inliers) for r in recs],
            fixed,
        )
        blocks.append('<div class="plot">' + img_tag(cc, "image/png", "cost and correspondences") + "</div>")
    res_html = section(
        "residuals", "Residuals, cost and correspondences", '<div class="plot-row">' + "".join(blocks) + "</div>"
    )
    return _convergence(data, fixed) + res_html


# ---------------------------------------------------------------------- run metadata
def total_seconds(data: ReportData) -> float | None:
    st = data.metadata.get("stage_seconds")
    if isinstance(st, dict) and st:
        try:
            if "total" in st:  # calibrate's log carries its own total beside the stages
                return float(st["total"])
            return float(sum(float(v) for v in st.values()))
        except (TypeError, ValueError):
            return None
    secs = [float(rec.seconds) for rec in data.iterations]
    return float(sum(secs)) if secs else None


def default_versions() -> dict[str, str]:
    return {"camlidar": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "opencv": cv2.__version__}


def _value_html(v: Any, depth: int = 0) -> str:
    if isinstance(v, dict):
        if not v:
            return "—"
        inner = "".join(f"<tr><th>{esc(str(k))}</th><td>{_value_html(x, depth + 1)}</td></tr>" for k, x in v.items())
        return f'<table class="kv inner">{inner}</table>'
    if isinstance(v, (list, tuple, np.ndarray)):
        items = list(v)
        if len(items) > 24:
            shown = ", ".join(esc(str(x)) for x in items[:20])
            return f"{len(items)} items: {shown}, … {esc(str(items[-1]))}"
        return ", ".join(esc(str(x)) for x in items) or "—"
    if isinstance(v, float):
        return num(v, "{:.6g}")
    return esc(str(v))


def run_metadata(data: ReportData) -> str:
    """The run's command, frames, seed, times and versions, and the final calibration.yaml."""
    md = dict(data.metadata)
    md.setdefault("dataset", data.dataset)
    if "versions" not in md:
        md["versions"] = default_versions()
    md.setdefault("report generated", _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"))
    order = ["dataset", "command", "frames_used", "seed", "stage_seconds", "versions"]
    keys = [k for k in order if k in md] + [k for k in md if k not in order]
    labels = {"frames_used": "frames used", "stage_seconds": "time per stage [s]"}
    rows = []
    for k in keys:
        v = md[k]
        if k == "command":
            cell = f"<code>{esc(str(v))}</code>"
        elif k == "stage_seconds" and isinstance(v, dict):
            total = total_seconds(data)
            v = {**{s: f"{float(x):.1f}" for s, x in v.items()}, "total": f"{total:.1f}" if total else "—"}
            cell = _value_html(v)
        else:
            cell = _value_html(v)
        rows.append(f"<tr><th>{esc(labels.get(k, str(k)))}</th><td>{cell}</td></tr>")
    yaml_text = data.final.to_yaml()
    calib = f"<details><summary>Final calibration (calibration.yaml)</summary><pre>{esc(yaml_text)}</pre></details>"
    return section("run", "Run", f'<table class="kv">{"".join(rows)}</table>{calib}')
