"""The report's tables: parameters (final ± σ, initial, change, 1σ pixel effect), errors, iterations."""

from __future__ import annotations

from camlidar import params
from camlidar.metrics import POOR_PX, rotation_error_deg, sigma_pixel_effect, translation_error
from camlidar.report.markup import esc, num, section, table, unit, value_pm
from camlidar.report.model import ReportData, fmt_value, iteration_states, report_sigmas, report_values

_PARAMETER_GROUPS = (
    ("Intrinsics", params.PINHOLE),
    ("Distortion", params.DISTORTION),
    ("Rotation: correction δ from the initial guess, about the camera axes", params.ROTATION),
    ("Translation (LiDAR origin in the camera frame)", params.TRANSLATION),
)


def parameter_table(data: ReportData) -> str:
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
    for title, names in _PARAMETER_GROUPS:
        extra = ""
        if names == params.DISTORTION and joint is not None:
            # The coefficients are correlated: their joint effect is the number to judge the lens by.
            extra = (
                f' <span class="joint">— all five together: 1σ moves the image border by <b>{joint:.2f} px</b></span>'
            )
        rows.append(f'<span class="group">{esc(title)}</span>{extra}')
        classes.append(
            "group-row poor" if names == params.DISTORTION and joint is not None and joint > POOR_PX else "group-row"
        )
        for k in names:
            eff = effect.get(k)
            row = [
                f"<b>{k}</b>{unit(k)}",
                value_pm(k, v1[k], sig.get(k)),
                fmt_value(k, v0[k]),
                fmt_value(k, v1[k] - v0[k]),
                num(eff, "{:.2f}"),
            ]
            if vg is not None:
                row += [fmt_value(k, vg[k]), fmt_value(k, v1[k] - vg[k])]
            rows.append(row)
            judged_jointly = joint is not None and k in params.DISTORTION
            classes.append("poor" if eff is not None and eff > POOR_PX and not judged_jointly else "")
    joint_note = (
        "; the distortion coefficients are correlated, so the lens is judged by the joint effect of all five "
        "(in the Distortion heading), not by each coefficient's own"
        if joint is not None
        else ""
    )
    note = (
        f"1σ from the final joint solve. “1σ effect” is how far a 1σ change moves image points (intrinsics: "
        f"worst case over the image border; rotation: f·σ; translation: at 10 m depth); rows above "
        f"{POOR_PX:g} px are highlighted{joint_note}. The rotation is shown as the correction applied to the initial "
        f"guess (R = exp(δ)·R<sub>initial</sub>); the full matrix is in the calibration file below."
    )
    return section("parameters", "Parameters", table(header, rows, "params", classes), note)


def errors_table(gt_err: dict[str, dict[str, float]]) -> str:
    if "final" not in gt_err:
        return ""
    labels = {
        "translation_cm": ("translation", "cm"),
        "rotation_deg": ("rotation", "deg"),
        "reprojection_px": ("intrinsic re-projection (median)", "px"),
        "points_px": ("LiDAR points drawn (median)", "px"),
    }
    keys = list(labels) + [k for k in gt_err["final"] if k not in labels]
    cols = [c for c in ("initial", "final") if c in gt_err]
    rows = []
    for k in keys:
        name, u = labels.get(k, (k, ""))
        rows.append([f"{esc(name)} <span class='unit'>{u}</span>"] + [num(gt_err[c].get(k), "{:.3f}") for c in cols])
    note = ("Errors against the ground-truth calibration (available in demo and evaluation runs only). "
            "LiDAR points drawn: how far from where the truth draws them the calibration draws the "
            "overlays' scan points; a rotation and a principal-point error that undo each other "
            "leave it small while the rotation and the lens are both off.")
    return section("errors", "Errors against ground truth", table(["error"] + cols, rows, "narrow"), note)


_ITERATION_HEADER = [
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


def _free_text(free: tuple[str, ...]) -> str:
    if set(free) == set(params.ALL):
        return "all 15"
    if set(free) == set(params.EXTRINSICS):
        return "extrinsic (6)"
    return ", ".join(free)


def iteration_table(data: ReportData) -> str:
    if not data.iterations:
        return ""
    gt = data.ground_truth
    header = list(_ITERATION_HEADER)
    if gt is not None:
        header += ["err t <span class='unit'>cm</span>", "err rot <span class='unit'>deg</span>"]
    rows = []
    for state in iteration_states(data)[1:]:
        rec = state.record
        inl = num(rec.inliers, "{:.0f}")
        if rec.correspondences:
            inl += f' <span class="muted">({100.0 * float(rec.inliers) / float(rec.correspondences):.0f}%)</span>'
        # The step the solve proposed, taken or not.
        row = [
            str(state.iteration),
            esc(str(rec.stage)),
            esc(_free_text(rec.free)),
            num(rec.correspondences, "{:.0f}"),
            inl,
            num(rec.cost_initial, "{:.4g}"),
            num(rec.cost_final, "{:.4g}"),
            f"{float(rec.change_rot_deg):.3f}",
            f"{100.0 * float(rec.change_trans_m):.2f}",
            num(rec.edge_alignment, "{:.4f}"),
            num(rec.edge_gain_t, "{:.1f}"),
            esc(str(rec.verdict)),
            num(rec.seconds, "{:.1f}"),
        ]
        if gt is not None:
            row += [
                f"{100.0 * translation_error(gt.T_cam_lidar, state.T_cam_lidar):.2f}",
                f"{rotation_error_deg(gt.T_cam_lidar, state.T_cam_lidar):.3f}",
            ]
        rows.append(row)
    note = ("“step”: how much that iteration's solve would move the extrinsic. A step is accepted only if "
            "the edge score (LiDAR depth edges on image edges, higher is better) does not fall below the best "
            "so far, its per-frame gains stand out of their noise (paired t over the frames ≥ 2) and it is "
            "within the stage's training range; the error columns are those of the calibration kept.")
    return section("iterations", "Iterations", '<div class="scroll">' + table(header, rows, "iters") + "</div>", note)

