"""The self-contained HTML page of the calibration report.

``render_report(data) -> str`` builds the page; ``write_report(path, data)`` writes it
atomically. All images are embedded as base64 (overlays as JPEG, plots as PNG); the page
uses no external file, font, script or network resource, so it can be mailed or archived
as one file. Plain string templates (no template engine dependency); every piece of text
that comes from the data is HTML-escaped.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.report import plots
from camlidar.report.model import (
    ALL_NAMES,
    DISTORTION_NAMES,
    EXTRINSIC_NAMES,
    INTRINSIC_NAMES,
    UNITS,
    ReportData,
    ReportWarning,
    all_warnings,
    final_counts,
    fmt_sigma,
    fmt_value,
    free_names,
    ground_truth_errors,
    intrinsics_fixed,
    iteration_states,
    report_sigmas,
    report_values,
    sigma_pixel_effect,
)
from camlidar.report.model import POOR_PX as _POOR_PX

JPEG_QUALITY = 85
OVERLAY_MAX_WIDTH = 1280  # wider images are downscaled after drawing to keep the page small
MAX_OVERLAY_FRAMES = 6  # more frames are thinned evenly: each pair of overlays adds ~0.5 MB to the page
MAX_OVERLAY_POINTS = 120_000  # per frame; a random subset beyond this (a dense scan adds nothing visible)

_ESC = html.escape


# ---------------------------------------------------------------------- images
def _b64_img(data: bytes, mime: str, alt: str, cls: str = "") -> str:
    b64 = base64.b64encode(data).decode("ascii")
    cls_attr = f' class="{cls}"' if cls else ""
    return f'<img{cls_attr} alt="{_ESC(alt)}" src="data:{mime};base64,{b64}">'


def encode_jpeg(image_rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image_rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(image_rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image_rgb[:, :, ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _depth_colors(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Turbo colour map, near = red, far = blue (uint8 RGB, (N,3))."""
    import cv2

    x = np.clip(depth / max_depth, 0.0, 1.0)
    idx = np.round((1.0 - x) * 255.0).astype(np.uint8)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]
    return lut[idx]


def _draw_overlay_fallback(
    image_rgb: np.ndarray, uv: np.ndarray, depth: np.ndarray, max_depth: float = 60.0, radius: int = 1
) -> np.ndarray:
    """Private stand-in for camlidar.report.overlay.draw_lidar_overlay (used when that module is absent):
    squares of side 2·radius+1, far points drawn first so that near ones stay on top."""
    out = np.array(image_rgb, dtype=np.uint8, copy=True)
    h, w = out.shape[:2]
    order = np.argsort(-depth)
    u = np.round(uv[order, 0]).astype(np.int64)
    v = np.round(uv[order, 1]).astype(np.int64)
    col = _depth_colors(depth[order], max_depth)
    for dv in range(-radius, radius + 1):
        for du in range(-radius, radius + 1):
            uu, vv = u + du, v + dv
            ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
            out[vv[ok], uu[ok]] = col[ok]
    return out


def _project_fallback(calib: Calibration, points_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from camlidar.geometry.transforms import transform_points

    p = transform_points(calib.T_cam_lidar, np.asarray(points_lidar, dtype=np.float64)[:, :3])
    uv, ok = calib.camera.project(p, in_image=True)
    return uv[ok], p[ok, 2]


def _overlay_functions():
    """(project(calib, pts) -> (uv, depth), draw(image, uv, depth, max_depth, radius)).

    Prefers the shared camlidar.report.overlay module; falls back to the private helpers
    above so the report works on its own."""
    try:
        from camlidar.report import overlay as _ov
    except ImportError:
        return _project_fallback, _draw_overlay_fallback

    def project(calib: Calibration, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uv, depth, mask = _ov.project_scan(calib, np.asarray(pts, dtype=np.float64)[:, :3], in_image=True)
        uv, depth, mask = np.asarray(uv), np.asarray(depth), np.asarray(mask, dtype=bool)
        if mask.size == uv.shape[0] and mask.size != int(mask.sum()):
            uv, depth = uv[mask], depth[mask]
        return uv, depth

    def draw(image, uv, depth, max_depth, radius):
        return _ov.draw_lidar_overlay(image, uv, depth, max_depth=max_depth, radius=radius)

    return project, draw


def _resize_for_page(image: np.ndarray) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    if w <= OVERLAY_MAX_WIDTH:
        return image
    s = OVERLAY_MAX_WIDTH / w
    return cv2.resize(image, (OVERLAY_MAX_WIDTH, max(1, int(round(h * s)))), interpolation=cv2.INTER_AREA)


def overlay_images(data: ReportData, seed: int = 0) -> list[tuple[str, np.ndarray, np.ndarray, int, int]]:
    """Per frame: (name, initial overlay, final overlay, points shown initial, points shown final)."""
    project, draw = _overlay_functions()
    rng = np.random.default_rng(seed)
    out = []
    frames = data.frames
    if len(frames) > MAX_OVERLAY_FRAMES:
        frames = [frames[int(round(i))] for i in np.linspace(0, len(frames) - 1, MAX_OVERLAY_FRAMES)]
    for fr in frames:
        img = np.asarray(fr.image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        img = img[:, :, :3].astype(np.uint8, copy=False)
        pts = np.asarray(fr.points_lidar, dtype=np.float64).reshape(-1, np.asarray(fr.points_lidar).shape[-1])[:, :3]
        if pts.shape[0] > MAX_OVERLAY_POINTS:
            pts = pts[rng.choice(pts.shape[0], MAX_OVERLAY_POINTS, replace=False)]
        radius = 1 if img.shape[1] <= 1600 else 2
        views = []
        for calib in (data.initial, data.final):
            uv, depth = project(calib, pts)
            views.append((_resize_for_page(draw(img, uv, depth, data.max_depth, radius)), int(len(depth))))
        out.append((fr.name, views[0][0], views[1][0], views[0][1], views[1][1]))
    return out


def depth_legend(max_depth: float) -> np.ndarray:
    """A colour bar drawn with the same drawing function as the overlays (so it always matches)."""
    _, draw = _overlay_functions()
    w, h = 360, 14
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    depth = np.maximum(uv[:, 0] / (w - 1) * max_depth, 1e-3)
    return draw(np.full((h, w, 3), 255, np.uint8), uv, depth, max_depth, 0)


# ---------------------------------------------------------------------- small html helpers
def _table(header: list[str], rows: list[list[str] | str], cls: str = "", row_classes: list[str] | None = None) -> str:
    """Cells are inserted as given (callers escape text); numbers are right-aligned via CSS.
    A row given as one string spans the whole table (a group heading)."""
    th = "".join(f"<th>{h}</th>" for h in header)
    body = []
    for i, r in enumerate(rows):
        rc = f' class="{row_classes[i]}"' if row_classes and row_classes[i] else ""
        if isinstance(r, str):
            body.append(f'<tr{rc}><td colspan="{len(header)}">{r}</td></tr>')
        else:
            body.append(f"<tr{rc}>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>")
    return f'<table class="{cls}"><thead><tr>{th}</tr></thead><tbody>{"".join(body)}</tbody></table>'


def _num(x: Any, fmt: str = "{:.3g}") -> str:
    if x is None:
        return "—"
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return _ESC(str(x))
    if not np.isfinite(xf):
        return "∞" if xf > 0 else "—"
    return fmt.format(xf)


def _unit(name: str) -> str:
    u = UNITS.get(name, "")
    return f' <span class="unit">{u}</span>' if u else ""


def _sigma_text(name: str, sigma: float | None) -> str:
    if sigma is None:
        return ""
    # The joint solve reports σ = 0 for parameters it held fixed.
    return "(fixed)" if sigma == 0.0 else f"± {fmt_sigma(name, sigma)}"


def _pm(name: str, value: float, sigma: float | None) -> str:
    s = fmt_value(name, value)
    if sigma == 0.0:
        # The joint solve reports σ = 0 for parameters it held fixed.
        s += ' <span class="pm">(fixed)</span>'
    elif sigma is not None:
        s += f' <span class="pm">± {fmt_sigma(name, sigma)}</span>'
    return s


def _section(anchor: str, title: str, body: str, note: str = "") -> str:
    note_html = f'<p class="note">{note}</p>' if note else ""
    return f'<section id="{anchor}"><h2>{_ESC(title)}</h2>{note_html}{body}</section>'


# ---------------------------------------------------------------------- page parts
_VERDICT = {
    "error": ("bad", "Do not use this calibration without checking the problems below"),
    "warning": ("warn", "Calibration finished with warnings — check them below"),
    "info": ("ok", "Calibration finished; no problems detected"),
    None: ("ok", "Calibration finished; no problems detected"),
}


def _header(data: ReportData, warns: list[ReportWarning], gt_err: dict[str, dict[str, float]]) -> str:
    worst = next((lvl for lvl in ("error", "warning", "info") if any(w.level == lvl for w in warns)), None)
    cls, verdict = _VERDICT[worst]
    n_err = sum(w.level == "error" for w in warns)
    n_warn = sum(w.level == "warning" for w in warns)
    counts = []
    if n_err:
        counts.append(f"{n_err} problem{'s' * (n_err > 1)}")
    if n_warn:
        counts.append(f"{n_warn} warning{'s' * (n_warn > 1)}")
    verdict_html = _ESC(verdict) + (f' <span class="count">({", ".join(counts)})</span>' if counts else "")

    cam = data.final.camera
    sig = report_sigmas(data.std)
    vals = report_values(cam, data.final.T_cam_lidar, data.initial.T_cam_lidar)
    n, m = final_counts(data)
    frames_used = data.metadata.get("frames_used")
    n_frames = len(frames_used) if isinstance(frames_used, (list, tuple)) else frames_used
    if n_frames is None:
        n_frames = len(data.frames) or None

    def card(label: str, value: str, sub: str = "") -> str:
        sub_html = f'<div class="sub">{sub}</div>' if sub else ""
        return f'<div class="card"><div class="label">{label}</div><div class="value">{value}</div>{sub_html}</div>'

    def param_card(label: str, names: tuple[str, ...], lead: str = "") -> str:
        rows = "".join(
            f"<tr><th>{k}</th><td>{fmt_value(k, vals[k])}</td><td class='pm'>{_sigma_text(k, sig.get(k))}</td></tr>"
            for k in names
        )
        lead_html = f'<div class="value">{lead}</div>' if lead else ""
        return f'<div class="card"><div class="label">{label}</div>{lead_html}<table class="mini">{rows}</table></div>'

    rot_change = float(np.linalg.norm([vals["rx"], vals["ry"], vals["rz"]]))
    result_cards = [
        param_card("Intrinsics <span class='unit'>px</span>", INTRINSIC_NAMES[:4]),
        param_card("Distortion", DISTORTION_NAMES),
        param_card(
            "Rotation: change from the initial guess <span class='unit'>deg</span>",
            EXTRINSIC_NAMES[:3],
            f"{rot_change:.3f}° <span class='unit'>in total</span>",
        ),
        param_card("Translation <span class='unit'>cm</span>", EXTRINSIC_NAMES[3:]),
    ]
    quality_cards = [
        card(
            "Frames used / inlier correspondences",
            f"{_num(n_frames, '{:.0f}')} / {_num(m, '{:.0f}')}",
            f"of {_num(n, '{:.0f}')} correspondences in the final solve" if n is not None else "",
        )
    ]
    if data.residuals_px.size and data.inliers.any():
        r = data.residuals_px[data.inliers]
        quality_cards.append(
            card(
                "Inlier residuals: median / 90 % <span class='unit'>px</span>",
                f"{np.median(r):.2f} / {np.percentile(r, 90):.2f}",
                f"{100.0 * (1.0 - data.inliers.mean()):.0f} % outliers",
            )
        )
    total_s = _total_seconds(data)
    if total_s is not None:
        quality_cards.append(card("Run time", _duration(total_s)))
    if "final" in gt_err:
        e, e0 = gt_err["final"], gt_err.get("initial", {})
        rows = "".join(
            f"<tr><th>{label}</th><td>{_num(e.get(key), '{:.3g}')} {unit}</td>"
            + (f"<td class='pm'>initial {_num(e0.get(key), '{:.3g}')}</td>" if e0 else "")
            + "</tr>"
            for key, label, unit in (
                ("translation_cm", "translation", "cm"),
                ("rotation_deg", "rotation", "deg"),
                ("reprojection_px", "re-projection", "px"),
            )
        )
        quality_cards.append(
            f'<div class="card"><div class="label">Error against ground truth</div><table class="mini">{rows}</table>'
            "</div>"
        )
    cards_html = (
        '<div class="cards-title">Final calibration (± 1σ)</div>'
        f'<div class="cards">{"".join(result_cards)}</div>'
        '<div class="cards-title">Data and fit</div>'
        f'<div class="cards">{"".join(quality_cards)}</div>'
    )
    when = data.metadata.get("date") or _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"""
<header>
  <div class="title-row">
    <div><h1>{_ESC(data.title)}</h1>
      <div class="subtitle">Dataset <b>{_ESC(str(data.dataset))}</b> · {_ESC(str(when))}
      · camera {cam.width}×{cam.height}</div></div>
  </div>
  <div class="verdict {cls}">{verdict_html}</div>
  {_warnings_box(warns)}
  {cards_html}
</header>"""


def _warnings_box(warns: list[ReportWarning]) -> str:
    if not warns:
        return '<div class="warnings"><div class="w ok"><span class="tag">OK</span>No warnings.</div></div>'
    tags = {"error": "PROBLEM", "warning": "WARNING", "info": "NOTE"}
    items = "".join(
        f'<div class="w {w.level}"><span class="tag">{tags[w.level]}</span>{_ESC(w.text)}</div>' for w in warns
    )
    return f'<div class="warnings" id="warnings">{items}</div>'


def _overlays(data: ReportData) -> str:
    if not data.frames:
        return _section("overlays", "LiDAR on image", "<p class='note'>No frames were given for overlays.</p>")
    rows = []
    for name, img0, img1, n0, n1 in overlay_images(data):
        rows.append(f"""
<div class="overlay-row">
  <figure class="initial"><figcaption><span class="badge initial">initial</span> {_ESC(name)}
    <span class="muted">· {n0} points</span></figcaption>{
            _b64_img(encode_jpeg(img0), "image/jpeg", f"{name} initial overlay")
        }</figure>
  <figure class="final"><figcaption><span class="badge final">final</span> {_ESC(name)}
    <span class="muted">· {n1} points</span></figcaption>{
            _b64_img(encode_jpeg(img1), "image/jpeg", f"{name} final overlay")
        }</figure>
</div>""")
    md = data.max_depth
    legend = f"""
<div class="legend"><span>depth</span><div class="bar">{
        _b64_img(encode_png(depth_legend(md)), "image/png", "depth colour bar")
    }
<div class="ticks">{"".join(f"<span>{md * k / 4:.0f}</span>" for k in range(5))}</div></div><span>m</span></div>"""
    # Layout switch without any script: radio buttons + CSS sibling selectors. "Blink" stacks
    # the two overlays in one place and shows the initial one while the pointer is over it,
    # which makes a small misalignment much easier to see than two images side by side.
    switch = (
        """
<input type="radio" name="ov-layout" id="ov-side" checked><input type="radio" name="ov-layout" id="ov-stack">
<input type="radio" name="ov-layout" id="ov-blink">
<div class="toolbar">"""
        + legend
        + """<div class="switch">layout
  <label for="ov-side">side by side</label><label for="ov-stack">stacked</label>
  <label for="ov-blink">blink (hover shows initial)</label></div></div>"""
    )
    note = (
        "LiDAR points projected with the initial guess and with the final calibration, coloured by depth. With a "
        "good calibration, depth edges (poles, car outlines, building edges) line up with the image edges; "
        "“blink” shows both in one place (the initial one while the pointer is over the image)."
    )
    body = switch + '<div class="overlay-rows">' + "".join(rows) + "</div>"
    return _section("overlays", "LiDAR on image: initial vs final", body, note)


def _parameter_table(data: ReportData) -> str:
    sig = report_sigmas(data.std)
    t0 = data.initial.T_cam_lidar
    v0 = report_values(data.initial.camera, t0, t0)
    v1 = report_values(data.final.camera, data.final.T_cam_lidar, t0)
    effect = sigma_pixel_effect(data.final.camera, data.std, data.covariance)
    joint = effect.get("distortion")
    gt = data.ground_truth
    vg = report_values(gt.camera, gt.T_cam_lidar, t0) if gt is not None else None
    header = ["parameter", "final ± 1σ", "initial", "change", "1σ effect <span class='unit'>px</span>"]
    if vg is not None:
        header += ["truth", "final − truth"]
    rows: list[list[str] | str] = []
    classes: list[str] = []
    groups = [
        ("Intrinsics", INTRINSIC_NAMES[:4]),
        ("Distortion", DISTORTION_NAMES),
        ("Rotation: correction δ from the initial guess, about the camera axes", EXTRINSIC_NAMES[:3]),
        ("Translation (LiDAR origin in the camera frame)", EXTRINSIC_NAMES[3:]),
    ]
    for title, names in groups:
        extra = ""
        if names == DISTORTION_NAMES and joint is not None:
            # The coefficients are correlated: their joint effect is the number to judge the lens by.
            extra = (
                f' <span class="joint">— all five together: 1σ moves the image border by <b>{joint:.2f} px</b></span>'
            )
        rows.append(f'<span class="group">{_ESC(title)}</span>{extra}')
        classes.append(
            "group-row poor" if names == DISTORTION_NAMES and joint is not None and joint > _POOR_PX else "group-row"
        )
        for k in names:
            eff = effect.get(k)
            eff_s = _num(eff, "{:.2f}")
            row = [
                f"<b>{k}</b>{_unit(k)}",
                _pm(k, v1[k], sig.get(k)),
                fmt_value(k, v0[k]),
                fmt_value(k, v1[k] - v0[k]),
                eff_s,
            ]
            if vg is not None:
                row += [fmt_value(k, vg[k]), fmt_value(k, v1[k] - vg[k])]
            rows.append(row)
            judged_jointly = joint is not None and k in DISTORTION_NAMES
            classes.append("poor" if eff is not None and eff > _POOR_PX and not judged_jointly else "")
    joint_note = (
        "; the distortion coefficients are correlated, so the lens is judged by the joint effect of all five "
        "(in the Distortion heading), not by each coefficient's own"
        if joint is not None
        else ""
    )
    note = (
        f"1σ from the final joint solve. “1σ effect” is how far a 1σ change moves image points (intrinsics: "
        f"worst case over the image border; rotation: f·σ; translation: at 10 m depth); rows above "
        f"{_POOR_PX:g} px are highlighted{joint_note}. The rotation is shown as the correction applied to the initial "
        f"guess (R = exp(δ)·R<sub>initial</sub>); the full matrix is in the calibration file below."
    )
    return _section("parameters", "Parameters", _table(header, rows, "params", classes), note)


def _errors_table(gt_err: dict[str, dict[str, float]]) -> str:
    if "final" not in gt_err:
        return ""
    labels = {
        "translation_cm": ("translation", "cm"),
        "rotation_deg": ("rotation", "deg"),
        "reprojection_px": ("intrinsic re-projection (median)", "px"),
    }
    keys = list(labels) + [k for k in gt_err["final"] if k not in labels]
    cols = [c for c in ("initial", "final") if c in gt_err]
    rows = []
    for k in keys:
        name, unit = labels.get(k, (k, ""))
        rows.append(
            [f"{_ESC(name)} <span class='unit'>{unit}</span>"] + [_num(gt_err[c].get(k), "{:.3f}") for c in cols]
        )
    note = "Errors against the ground-truth calibration (available in demo and evaluation runs only)."
    return _section("errors", "Errors against ground truth", _table(["error"] + cols, rows, "narrow"), note)


def _plots(data: ReportData) -> str:
    states = iteration_states(data)
    t0 = data.initial.T_cam_lidar
    sig = report_sigmas(data.std)
    values = [s.values(t0) for s in states]
    xs = [float(i) for i in range(len(states))]
    gt = data.ground_truth
    vg = report_values(gt.camera, gt.T_cam_lidar, t0) if gt is not None else {}
    titles = {"rx": "δrx", "ry": "δry", "rz": "δrz"}
    panels = [
        plots.SeriesPanel(titles.get(k, k), UNITS[k], xs, [v[k] for v in values], sig.get(k), vg.get(k))
        for k in ALL_NAMES
    ]
    fixed = [intrinsics_fixed(rec.get("free")) for rec in data.iterations]
    parts = []
    if data.iterations:
        conv = plots.convergence_grid(panels, fixed, ncols=5)
        parts.append('<div class="plot">' + _b64_img(conv, "image/png", "parameter convergence") + "</div>")
        note = (
            "Each parameter after every iteration (iteration 0 = initial guess). Grey background: iterations in "
            "which the intrinsics were held fixed and only the extrinsic was solved. Blue band: final value ± 1σ."
        )
        conv_html = _section("convergence", "Convergence of the parameters", "".join(parts), note)
    else:
        conv_html = _section(
            "convergence", "Convergence of the parameters", "<p class='note'>No iterations were recorded.</p>"
        )
    hist = plots.residual_histogram(data.residuals_px, data.inliers, data.inlier_threshold_px)
    its = [s.iteration for s in states[1:]]
    blocks = ['<div class="plot">' + _b64_img(hist, "image/png", "residual histogram") + "</div>"]
    if data.iterations:

        def col(key: str) -> list[float]:
            return [float(rec[key]) if rec.get(key) is not None else np.nan for rec in data.iterations]

        cc = plots.cost_and_counts(
            its, col("cost_initial"), col("cost_final"), col("correspondences"), col("inliers"), fixed
        )
        blocks.append('<div class="plot">' + _b64_img(cc, "image/png", "cost and correspondences") + "</div>")
    res_html = _section(
        "residuals", "Residuals, cost and correspondences", '<div class="plot-row">' + "".join(blocks) + "</div>"
    )
    return conv_html + res_html


def _iteration_table(data: ReportData) -> str:
    if not data.iterations:
        return ""
    from camlidar.geometry.transforms import rotation_angle
    from camlidar.metrics import rotation_error_deg, translation_error

    states = iteration_states(data)
    gt = data.ground_truth
    header = [
        "iter",
        "stage",
        "free",
        "correspondences",
        "inliers",
        "cost before",
        "cost after",
        "step rot <span class='unit'>deg</span>",
        "step t <span class='unit'>cm</span>",
        "edge score",
        "gain t",
        "verdict",
        "time <span class='unit'>s</span>",
    ]
    if gt is not None:
        header += ["err t <span class='unit'>cm</span>", "err rot <span class='unit'>deg</span>"]
    rows = []
    for a, b in zip(states[:-1], states[1:]):
        rec = b.record
        free = free_names(rec.get("free"))
        if set(free) == set(ALL_NAMES):
            free_s = "all 15"
        elif set(free) == set(EXTRINSIC_NAMES):
            free_s = "extrinsic (6)"
        else:
            free_s = ", ".join(free)
        n, m = rec.get("correspondences"), rec.get("inliers")
        inl = _num(m, "{:.0f}")
        if n and m is not None:
            inl += f' <span class="muted">({100.0 * float(m) / float(n):.0f}%)</span>'
        # The step the solve proposed, taken or not (older logs: the change of the kept state).
        if rec.get("change_rot_deg") is not None and rec.get("change_trans_m") is not None:
            step_r, step_t = float(rec["change_rot_deg"]), 100.0 * float(rec["change_trans_m"])
        else:
            step_r = np.degrees(rotation_angle(b.T_cam_lidar[:3, :3] @ a.T_cam_lidar[:3, :3].T))
            step_t = 100.0 * np.linalg.norm(b.T_cam_lidar[:3, 3] - a.T_cam_lidar[:3, 3])
        verdict = rec.get("verdict") or ({True: "accepted", False: "refused"}.get(rec.get("accepted"), ""))
        row = [
            str(b.iteration),
            _ESC(str(rec.get("stage", ""))),
            _ESC(free_s),
            _num(n, "{:.0f}"),
            inl,
            _num(rec.get("cost_initial"), "{:.4g}"),
            _num(rec.get("cost_final"), "{:.4g}"),
            f"{step_r:.3f}",
            f"{step_t:.2f}",
            _num(rec.get("edge_alignment"), "{:.4f}"),
            _num(rec.get("edge_gain_t"), "{:.1f}"),
            _ESC(str(verdict)),
            _num(rec.get("seconds"), "{:.1f}"),
        ]
        if gt is not None:
            row += [
                f"{100.0 * translation_error(gt.T_cam_lidar, b.T_cam_lidar):.2f}",
                f"{rotation_error_deg(gt.T_cam_lidar, b.T_cam_lidar):.3f}",
            ]
        rows.append(row)
    note = ("“step”: how much that iteration's solve would move the extrinsic. A step is accepted only if "
            "the edge score (LiDAR depth edges on image edges, higher is better) does not fall below the best "
            "so far, its per-frame gains stand out of their noise (paired t over the frames ≥ 2) and it is "
            "within the stage's training range; the error columns are those of the calibration kept.")
    return _section("iterations", "Iterations", '<div class="scroll">' + _table(header, rows, "iters") + "</div>", note)


def _total_seconds(data: ReportData) -> float | None:
    st = data.metadata.get("stage_seconds")
    if isinstance(st, dict) and st:
        try:
            if "total" in st:  # calibrate's log carries its own total beside the stages
                return float(st["total"])
            return float(sum(float(v) for v in st.values()))
        except (TypeError, ValueError):
            return None
    secs = [rec.get("seconds") for rec in data.iterations if rec.get("seconds") is not None]
    return float(sum(secs)) if secs else None


def _duration(s: float) -> str:
    if s < 60:
        return f"{s:.1f} s"
    if s < 3600:
        return f"{int(s // 60)} min {s % 60:.0f} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60)} min"


def default_versions() -> dict[str, str]:
    import camlidar

    out = {"camlidar": camlidar.__version__, "python": platform.python_version(), "numpy": np.__version__}
    try:
        import cv2

        out["opencv"] = cv2.__version__
    except ImportError:
        pass
    return out


def _value_html(v: Any, depth: int = 0) -> str:
    if isinstance(v, dict):
        if not v:
            return "—"
        inner = "".join(f"<tr><th>{_ESC(str(k))}</th><td>{_value_html(x, depth + 1)}</td></tr>" for k, x in v.items())
        return f'<table class="kv inner">{inner}</table>'
    if isinstance(v, (list, tuple, np.ndarray)):
        items = list(v)
        if len(items) > 24:
            shown = ", ".join(_ESC(str(x)) for x in items[:20])
            return f"{len(items)} items: {shown}, … {_ESC(str(items[-1]))}"
        return ", ".join(_ESC(str(x)) for x in items) or "—"
    if isinstance(v, float):
        return _num(v, "{:.6g}")
    return _ESC(str(v))


def _metadata(data: ReportData) -> str:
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
            cell = f"<code>{_ESC(str(v))}</code>"
        elif k == "stage_seconds" and isinstance(v, dict):
            total = _total_seconds(data)
            v = {**{s: f"{float(x):.1f}" for s, x in v.items()}, "total": f"{total:.1f}" if total else "—"}
            cell = _value_html(v)
        else:
            cell = _value_html(v)
        rows.append(f"<tr><th>{_ESC(labels.get(k, str(k)))}</th><td>{cell}</td></tr>")
    yaml_text = data.final.to_yaml()
    calib = f"<details><summary>Final calibration (calibration.yaml)</summary><pre>{_ESC(yaml_text)}</pre></details>"
    return _section("run", "Run", f'<table class="kv">{"".join(rows)}</table>{calib}')


_CSS = """
:root { --bad:#c0392b; --bad-bg:#fdecea; --warn:#b7791f; --warn-bg:#fff6e0; --info:#2b6cb0; --info-bg:#ebf4ff;
  --ok:#2f855a; --ok-bg:#e6f6ec; --fg:#1f2933; --muted:#66788a; --line:#d9e0e7; --final:#1f6fb4; --initial:#8c8c8c; }
* { box-sizing: border-box; }
body { margin:0; font-family: -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, "DejaVu Sans", sans-serif;
  color:var(--fg); background:#f4f6f8; font-size:14px; line-height:1.45; }
main { max-width:1360px; margin:0 auto; padding:0 20px 40px; }
nav { position:sticky; top:0; z-index:5; background:#1f2933; color:#fff; padding:8px 20px; font-size:13px; }
nav a { color:#cfe3f7; text-decoration:none; margin-right:18px; }
nav b { margin-right:24px; }
header { background:#fff; border:1px solid var(--line); border-radius:8px; padding:18px 22px; margin-top:16px; }
h1 { margin:0; font-size:22px; }
.subtitle { color:var(--muted); margin-top:2px; }
.verdict { margin:14px 0 12px; padding:10px 14px; border-radius:6px; font-weight:600; font-size:15px;
  border-left:6px solid; }
.verdict.ok { background:var(--ok-bg); border-color:var(--ok); color:#22543d; }
.verdict.warn { background:var(--warn-bg); border-color:var(--warn); color:#7b4f0f; }
.verdict.bad { background:var(--bad-bg); border-color:var(--bad); color:#8b1e14; }
.verdict .count { font-weight:400; }
.cards { display:grid; grid-template-columns:repeat(4, minmax(0, 1fr)); gap:10px; }
.cards-title { font-size:12px; font-weight:600; color:var(--muted); letter-spacing:.02em;
  margin:12px 0 5px; }
table.mini th, table.mini td { border:none; padding:1px 8px 1px 0; background:none; font-size:13.5px; }
table.mini th { font-weight:600; color:var(--fg); text-align:left; width:34px; }
table.mini td { text-align:right; } table.mini td.pm { text-align:left; color:var(--muted); }
.card .value + table.mini { margin-top:2px; }
.card { border:1px solid var(--line); border-radius:6px; padding:8px 12px; background:#fbfcfd; }
.card .label { color:var(--muted); font-size:12px; }
.card .value { font-size:16px; font-weight:600; font-variant-numeric:tabular-nums; }
.card .sub { color:var(--muted); font-size:12px; font-variant-numeric:tabular-nums; }
.pm { color:var(--muted); font-weight:400; }
.unit { color:var(--muted); font-weight:400; font-size:11px; }
.warnings { margin:0 0 4px; display:flex; flex-direction:column; gap:6px; }
.w { padding:9px 12px; border-radius:6px; border-left:6px solid; background:#fff; }
.w .tag { display:inline-block; min-width:78px; font-weight:700; font-size:11px; letter-spacing:.04em; }
.w.error { background:var(--bad-bg); border-color:var(--bad); } .w.error .tag { color:var(--bad); }
.w.warning { background:var(--warn-bg); border-color:var(--warn); } .w.warning .tag { color:var(--warn); }
.w.info { background:var(--info-bg); border-color:var(--info); } .w.info .tag { color:var(--info); }
.w.ok { background:var(--ok-bg); border-color:var(--ok); } .w.ok .tag { color:var(--ok); }
section { background:#fff; border:1px solid var(--line); border-radius:8px; padding:14px 22px 18px; margin-top:16px; }
h2 { font-size:17px; margin:0 0 6px; }
.note { color:var(--muted); margin:0 0 10px; font-size:13px; }
.muted { color:var(--muted); }
.overlay-row { display:grid; grid-template-columns:1fr 1fr; gap:12px; margin-bottom:12px; }
#overlays input[type=radio] { position:absolute; opacity:0; pointer-events:none; }
.toolbar { display:flex; justify-content:space-between; align-items:flex-start; flex-wrap:wrap; gap:10px; }
.switch { font-size:12px; color:var(--muted); }
.switch label { display:inline-block; margin-left:6px; padding:2px 10px; border:1px solid var(--line);
  border-radius:12px; cursor:pointer; color:var(--fg); background:#fff; }
#ov-side:checked ~ .toolbar label[for=ov-side], #ov-stack:checked ~ .toolbar label[for=ov-stack],
#ov-blink:checked ~ .toolbar label[for=ov-blink] { background:var(--final); border-color:var(--final); color:#fff; }
#ov-stack:checked ~ .overlay-rows .overlay-row, #ov-blink:checked ~ .overlay-rows .overlay-row {
  grid-template-columns:1fr; }
#ov-blink:checked ~ .overlay-rows figure { grid-area:1 / 1; }
#ov-blink:checked ~ .overlay-rows figure.initial { z-index:1; opacity:0; background:#fff; }
#ov-blink:checked ~ .overlay-rows .overlay-row:hover figure.initial { opacity:1; }
figure { margin:0; }
figure img { width:100%; height:auto; display:block; border-radius:4px; border:1px solid var(--line); }
figcaption { font-size:12px; margin-bottom:3px; }
.badge { display:inline-block; padding:0 7px; border-radius:9px; color:#fff; font-size:11px; font-weight:600; }
.badge.initial { background:var(--initial); } .badge.final { background:var(--final); }
.legend { display:flex; align-items:flex-start; gap:8px; font-size:12px; color:var(--muted); margin-bottom:10px; }
.legend .bar { width:360px; } .legend .bar img { width:360px; height:14px; display:block; border-radius:2px; }
.legend .ticks { display:flex; justify-content:space-between; }
.plot img { max-width:100%; height:auto; display:block; margin:0 auto; }
.plot-row { display:grid; grid-template-columns:2fr 3fr; gap:16px; align-items:start; }
.plot-row .plot img { width:100%; }
table { border-collapse:collapse; font-variant-numeric:tabular-nums; }
table.iters { width:100%; }
table.iters th, table.iters td { padding:4px 6px; }
table.iters td:nth-child(12) { white-space:normal; text-align:left; min-width:11em; }
table.iters th:nth-child(12) { text-align:left; }
div.scroll { overflow-x:auto; }
table.params td, table.params th { padding:4px 16px; }
th, td { padding:4px 10px; border-bottom:1px solid var(--line); text-align:right; white-space:nowrap; }
th { background:#f0f3f6; font-weight:600; font-size:12px; }
td:first-child, th:first-child { text-align:left; }
table.iters td:nth-child(2), table.iters td:nth-child(3), table.iters th:nth-child(2),
table.iters th:nth-child(3) { text-align:left; }
tr.group-row td { background:#fafbfc; text-align:left; padding-top:8px; }
.group { font-weight:600; color:var(--muted); font-size:12px; }
.joint { font-size:12px; color:var(--fg); }
tr.poor td { background:var(--warn-bg); }
table.narrow { min-width:380px; }
table.kv th { text-align:left; vertical-align:top; width:190px; background:none; border-bottom:1px solid var(--line); }
table.kv td { text-align:left; white-space:normal; }
table.kv.inner th, table.kv.inner td { border:none; padding:1px 12px 1px 0; font-size:13px; width:auto; }
code, pre { font-family: "SFMono-Regular", Consolas, "DejaVu Sans Mono", monospace; font-size:12.5px; }
code { background:#f0f3f6; padding:1px 5px; border-radius:3px; white-space:pre-wrap; word-break:break-all; }
details { margin-top:12px; } summary { cursor:pointer; font-weight:600; }
pre { background:#f6f8fa; border:1px solid var(--line); border-radius:6px; padding:10px; overflow-x:auto; }
footer { color:var(--muted); font-size:12px; text-align:center; margin-top:18px; }
@media (max-width: 900px) { .overlay-row, .plot-row, .cards { grid-template-columns:1fr; } }
"""


def render_report(data: ReportData) -> str:
    """The whole report as one self-contained HTML string."""
    warns = all_warnings(data)
    gt_err = ground_truth_errors(data)
    links = [
        ("warnings", "Warnings"),
        ("overlays", "Overlays"),
        ("convergence", "Convergence"),
        ("residuals", "Residuals"),
        ("errors", "Errors") if gt_err else None,
        ("parameters", "Parameters"),
        ("iterations", "Iterations") if data.iterations else None,
        ("run", "Run"),
    ]
    nav = "".join(f'<a href="#{a}">{t}</a>' for a, t in filter(None, links))
    body = [
        _header(data, warns, gt_err),
        _overlays(data),
        _plots(data),
        _errors_table(gt_err),
        _parameter_table(data),
        _iteration_table(data),
        _metadata(data),
    ]
    import camlidar

    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_ESC(data.title)} — {_ESC(str(data.dataset))}</title>
<style>{_CSS}</style></head>
<body>
<nav><b>camlidar</b>{nav}</nav>
<main>
{"".join(body)}
<footer>Generated by camlidar {camlidar.__version__}. This page is self-contained: it needs no other file.</footer>
</main></body></html>
"""


def write_report(path: str | os.PathLike, data: ReportData) -> Path:
    """Render and write the report atomically (temp file + rename); returns the path."""
    text = render_report(data)
    path = Path(path)
    atomic_write_text(path, text)
    return path
