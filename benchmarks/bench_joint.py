"""Benchmark and accuracy study of the joint intrinsic+extrinsic solve (issue #4).

Run by hand (2 cores):  .venv/bin/python benchmarks/bench_joint.py [--draws 50] [--repeats 5] [--only timing]
(pyceres is optional: without it that row is left out).

1. Timing on 20,000 correspondences (20 frames, 2-60 m, 1 px noise, 30 % gross outliers,
   start ±10 % intrinsics, 5° / 0.3 m extrinsic): camlidar's numpy LM+IRLS against
   scipy.optimize.least_squares (trf, analytic Jacobian, the per-correspondence robust
   loss written into the residual) and, when importable, pyceres (one 2-D residual block
   per correspondence with CauchyLoss and a quaternion manifold).
2. Accuracy against the Cramér-Rao bound (Jacobian at the truth), prior on and off.
3. The covariance's predicted standard deviations against the spread over noise draws.

Prints tables and writes them to benchmarks/results_joint.md.
"""

from __future__ import annotations

import os

# One BLAS thread: the solve's BLAS work is 15x40k products, where a second thread costs
# more in start-up than it saves (measured: CPU 0.21 s with 1 thread vs 0.39 s with 2 on
# 20k matches); the second core stays free for the rest of the pipeline.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rich.progress import track  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from camlidar.data.calibration import Calibration, atomic_write_text  # noqa: E402
from camlidar.geometry.transforms import make_pose, matrix_to_quat, quat_to_matrix  # noqa: E402
from camlidar.metrics import calibration_errors  # noqa: E402
from camlidar.optimize.joint import _PP_PRIOR_FRACTION, joint_optimize  # noqa: E402
from camlidar.optimize.losses import loss_rho, loss_weight  # noqa: E402
from camlidar.optimize.residuals import Problem, State  # noqa: E402
from camlidar.params import ALL  # noqa: E402

# The synthetic correspondence sets are test fixtures (tests/fixtures/synthetic.py).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fixtures.synthetic import (  # noqa: E402
    cramer_rao_bound,
    make_correspondences,
    metric_bounds,
    param_error,
    perturb_calibration,
)

UNITS = {
    n: ("px" if n in ("fx", "fy", "cx", "cy") else "°" if n[0] == "r" else "cm" if n[0] == "t" else "")
    for n in ALL
}


def human(name: str, v: float) -> float:
    if name in ("rx", "ry", "rz"):
        return math.degrees(v)
    if name in ("tx", "ty", "tz"):
        return 100.0 * v
    return v




# ------------------------------------------------------------------ alternative backends
def solve_scipy(points, pixels, init: Calibration, scale_px: float = 2.0) -> tuple[Calibration, int]:
    """scipy.optimize.least_squares with the same model, loss, scales and analytic Jacobian.

    scipy's own loss acts per residual component, so the per-correspondence Cauchy loss is
    folded into the residual: r̃ = α r with α = sqrt(ρ(s)/s), so Σ||r̃||² = Σρ(s); its
    Jacobian α J + r (dα/ds) 2 rᵀJ. The extrinsic is a rotation vector about the stage's
    starting rotation (a local chart, re-anchored every stage).
    """
    cam = init.camera
    prob = Problem(points, pixels, np.ones(len(points)), cam.width, cam.height)
    st = State(cam.params.copy(), init.T_cam_lidar[:3, :3].copy(), init.T_cam_lidar[:3, 3].copy())
    free_idx = np.arange(15)
    r0, valid0 = prob.residuals(st, np.arange(len(points)))
    start = min(float(np.median(np.linalg.norm(r0[valid0], axis=1))), 0.25 * math.hypot(cam.width, cam.height))
    scales, sc = [], max(start, scale_px)
    while sc > 1.5 * scale_px:
        scales.append(sc)
        sc /= 2
    scales.append(scale_px)
    nfev = 0
    for k, c in enumerate(scales):
        ref = st
        idx = np.nonzero(prob.residuals(ref, np.arange(len(points)))[1])[0]

        def state(x, ref=ref):
            return ref.step(x, free_idx)

        def fun(x, c=c, idx=idx):
            r, valid = prob.residuals(state(x), idx)
            s = np.einsum("ij,ij->i", r, r)
            alpha = np.sqrt(loss_rho(s, c, "cauchy") / np.maximum(s, 1e-300))
            alpha = np.where(s > 1e-12, alpha, 1.0)
            out = r * alpha[:, None]
            out[~valid] = math.sqrt(prob.s_fold) / math.sqrt(2)
            return out.ravel()

        def jac(x, c=c, idx=idx):
            cur = state(x)
            r, valid, j = prob.linearize(cur, idx, free_idx)
            # A left step at x composes with x's rotation: for the local chart the exact
            # derivative differs from the left-perturbation Jacobian by O(|x|), which the
            # trust region absorbs; this is the usual approximation of such wrappers.
            s = np.einsum("ij,ij->i", r, r)
            rho = loss_rho(s, c, "cauchy")
            alpha = np.where(s > 1e-12, np.sqrt(rho / np.maximum(s, 1e-300)), 1.0)
            dalpha = np.where(
                s > 1e-12, (loss_weight(s, c, "cauchy") * s - rho) / (2 * alpha * np.maximum(s, 1e-300) ** 2), 0.0
            )
            rtj = np.einsum("ni,nij->nj", r, j)
            jt = alpha[:, None, None] * j + (2 * dalpha)[:, None, None] * r[:, :, None] * rtj[:, None, :]
            jt[~valid] = 0.0
            return jt.reshape(-1, 15)

        last = k == len(scales) - 1
        sol = least_squares(
            fun,
            np.zeros(15),
            jac=jac,
            method="trf",
            x_scale="jac",
            ftol=1e-10 if last else 1e-5,
            max_nfev=100 if last else 15,
        )
        nfev += sol.nfev
        st = state(sol.x)
    return Calibration(st.camera(cam.width, cam.height), make_pose(st.r, st.t)), nfev


def _project_one(p: np.ndarray, xc: np.ndarray):
    """Pixel of one camera-frame point with d/dX (2,3) and d/dintrinsics (2,9), scalar code
    (a Camera object per call would spend its time in the r_max root finding)."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = p
    z = xc[2]
    x = xc[0] / z
    y = xc[1] / z
    r2 = x * x + y * y
    f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    df = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    xd = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * f + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    jd = np.array(
        [
            [f + 2 * x * x * df + 2 * p1 * y + 6 * p2 * x, 2 * x * y * df + 2 * p1 * x + 2 * p2 * y],
            [2 * x * y * df + 2 * p1 * x + 2 * p2 * y, f + 2 * y * y * df + 6 * p1 * y + 2 * p2 * x],
        ]
    )
    jn = np.array([[1 / z, 0, -x / z], [0, 1 / z, -y / z]])
    jx = np.array([[fx], [fy]]) * (jd @ jn)
    r4 = r2 * r2
    ji = np.array(
        [
            [xd, 0, 1, 0, fx * x * r2, fx * x * r4, fx * 2 * x * y, fx * (r2 + 2 * x * x), fx * x * r4 * r2],
            [0, yd, 0, 1, fy * y * r2, fy * y * r4, fy * (r2 + 2 * y * y), fy * 2 * x * y, fy * y * r4 * r2],
        ]
    )
    return jx, ji, (fx * xd + cx, fy * yd + cy)


def solve_pyceres(points, pixels, init: Calibration, scale_px: float = 2.0) -> tuple[Calibration, int] | None:
    """pyceres with one 2-D residual block per correspondence (the paper's setup), CauchyLoss
    applied to the block's squared norm, quaternion manifold; a single scale stage started
    from the graduated numpy solve's first stage would not be a fair comparison, so it runs
    the same graduated scales, one Ceres solve per scale."""
    try:
        import pyceres
    except ImportError:
        return None

    cam = init.camera
    w, h = cam.width, cam.height

    class Reproj(pyceres.CostFunction):
        def __init__(self, x, uv):
            super().__init__()
            self.set_num_residuals(2)
            self.set_parameter_block_sizes([9, 4, 3])
            self.x = x
            self.uv = uv

        def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802 - Ceres' name
            p, q, t = parameters
            qw, qx, qy, qz = q
            u = np.array([qx, qy, qz])
            v = self.x
            uv_dot = float(u @ v)
            cr = np.cross(u, v)
            xc = (qw * qw - u @ u) * v + 2 * uv_dot * u + 2 * qw * cr + t
            if xc[2] <= 0:
                return False
            jx, ji, pix = _project_one(p, xc)
            residuals[0] = pix[0] - self.uv[0]
            residuals[1] = pix[1] - self.uv[1]
            if jacobians is not None:
                if jacobians[0] is not None:
                    jacobians[0][:] = ji.ravel()
                if jacobians[1] is not None:
                    # R(q) v = (w² − u·u) v + 2 (u·v) u + 2 w (u × v) for unit q = (w, u).
                    dq = np.empty((3, 4))
                    dq[:, 0] = 2 * qw * v + 2 * cr
                    eye = np.eye(3)
                    for k in range(3):
                        dq[:, 1 + k] = -2 * u[k] * v + 2 * v[k] * u + 2 * uv_dot * eye[k] + 2 * qw * np.cross(eye[k], v)
                    jacobians[1][:] = (jx @ dq).ravel()
                if jacobians[2] is not None:
                    jacobians[2][:] = jx.ravel()
            return True

    p = cam.params.copy()
    q = matrix_to_quat(init.T_cam_lidar[:3, :3])
    t = init.T_cam_lidar[:3, 3].copy()
    prob0 = Problem(points, pixels, np.ones(len(points)), w, h)
    r0, v0 = prob0.residuals(State(p, init.T_cam_lidar[:3, :3], t), np.arange(len(points)))
    sc = max(min(float(np.median(np.linalg.norm(r0[v0], axis=1))), 0.25 * math.hypot(w, h)), scale_px)
    scales = []
    while sc > 1.5 * scale_px:
        scales.append(sc)
        sc /= 2
    scales.append(scale_px)
    iters = 0
    costs = [Reproj(points[i], pixels[i]) for i in range(len(points))]
    for k, c in enumerate(scales):
        problem = pyceres.Problem()
        for cf in costs:
            problem.add_residual_block(cf, pyceres.CauchyLoss(c), [p, q, t])
        problem.set_manifold(q, pyceres.QuaternionManifold())
        opts = pyceres.SolverOptions()
        opts.linear_solver_type = pyceres.LinearSolverType.DENSE_QR
        opts.max_num_iterations = 100 if k == len(scales) - 1 else 15
        opts.function_tolerance = 1e-10 if k == len(scales) - 1 else 1e-5
        opts.num_threads = 2
        summary = pyceres.SolverSummary()
        pyceres.solve(opts, problem, summary)
        iters += summary.num_successful_steps + summary.num_unsuccessful_steps
    r = quat_to_matrix(q)
    return Calibration(cam.with_params(p), make_pose(r, t)), iters


# ------------------------------------------------------------------ studies
def _timed(fn, repeats: int):
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return min(walls), float(np.median(walls)), min(cpus), out


def timing(cs, init, repeats: int) -> list[tuple]:
    """(backend, wall min, wall median, cpu min, work, errors) per backend. On a shared
    machine the minimum wall time is the least disturbed by other processes; CPU time
    (both threads summed) is what the solve itself costs."""
    rows = []
    wmin, wmed, cmin, res = _timed(lambda: joint_optimize(cs.points_lidar, cs.pixels, init), repeats)
    met = calibration_errors(cs.truth, res.calibration)
    rows.append(("numpy LM + IRLS (camlidar)", wmin, wmed, cmin, f"{res.summary.iterations} it", met))
    wmin, wmed, cmin, (est, nfev) = _timed(lambda: solve_scipy(cs.points_lidar, cs.pixels, init), max(1, repeats // 3))
    rows.append(("scipy least_squares trf", wmin, wmed, cmin, f"{nfev} fev", calibration_errors(cs.truth, est)))
    try:
        import pyceres  # noqa: F401
    except ImportError:
        return rows
    wmin, wmed, cmin, (est, iters) = _timed(lambda: solve_pyceres(cs.points_lidar, cs.pixels, init), 1)
    rows.append(("pyceres, 1 block/match", wmin, wmed, cmin, f"{iters} it", calibration_errors(cs.truth, est)))
    return rows


def crb_study(cs, init) -> tuple[list, dict]:
    rows = []
    extra = {}
    pp_auto = _PP_PRIOR_FRACTION * max(cs.truth.camera.width, cs.truth.camera.height)
    for label, pp in ((f"prior on (σ_pp = {pp_auto:.0f} px)", "auto"), ("prior off (no ppp)", None)):
        res = joint_optimize(cs.points_lidar, cs.pixels, init, pp_prior_sigma_px=pp)
        crb = cramer_rao_bound(cs, pp_prior_sigma_px=pp_auto if pp == "auto" else None)
        sd = np.sqrt(np.diag(crb))
        err = param_error(cs.truth, res.calibration)
        met = calibration_errors(cs.truth, res.calibration)
        mb = metric_bounds(cs.truth, crb, n_draws=200, seed=3)
        maha = float(err @ np.linalg.solve(crb, err))
        rows.append((label, err, sd, met, mb, maha, res))
        extra[label] = res
    return rows, extra


def mc_study(draws: int, n_points: int):
    base = make_correspondences(n_points=n_points, seed=11)
    ests, preds = [], []
    for k in track(range(draws), description="noise draws"):
        # Same geometry (points of draw 0), new noise and new outliers per draw.
        rng = np.random.default_rng(5000 + k)
        cam = base.truth.camera
        uv_true, _ = cam.project(base.points_lidar @ base.truth.T_cam_lidar[:3, :3].T + base.truth.T_cam_lidar[:3, 3])
        pixels = uv_true + rng.normal(0.0, 1.0, uv_true.shape)
        out = rng.random(len(pixels)) < 0.3
        pixels[out] = np.stack(
            [rng.uniform(-0.5, cam.width - 0.5, out.sum()), rng.uniform(-0.5, cam.height - 0.5, out.sum())], 1
        )
        init = perturb_calibration(base.truth, seed=7000 + k)
        res = joint_optimize(base.points_lidar, pixels, init)
        ests.append(param_error(base.truth, res.calibration))
        preds.append([res.std[n] for n in ALL])
    ests = np.array(ests)
    preds = np.array(preds)
    spread = ests.std(axis=0, ddof=1)
    pred = np.sqrt(np.mean(preds**2, axis=0))
    return spread, pred, ests.mean(axis=0)


def robustness_study(n_starts: int = 12) -> list[tuple]:
    """Failures (> 0.1° or > 0.5 cm) over random starts for three loss-scale schedules."""
    cases = [(0.10, 5.0, 0.3, 0.3), (0.20, 20.0, 1.0, 0.5), (0.20, 30.0, 1.5, 0.6)]
    variants = [
        ("plain Cauchy 2 px", dict(graduated=False)),
        ("graduated from 4x (default)", dict()),
        ("graduated from median residual", dict(initial_loss_scale_px=-1.0)),
    ]
    rows = []
    for rel, deg, m, of in track(cases, description="robustness"):
        for label, kw in variants:
            fails, its = 0, []
            for k in range(n_starts):
                cs = make_correspondences(n_points=5000, seed=700 + k, outlier_fraction=of)
                init = perturb_calibration(cs.truth, seed=800 + k, intrinsic_rel=rel, rotation_deg=deg, translation_m=m)
                kw2 = dict(kw)
                if kw2.get("initial_loss_scale_px") == -1.0:
                    r, ok = init.camera.project(
                        cs.points_lidar @ init.T_cam_lidar[:3, :3].T + init.T_cam_lidar[:3, 3]
                    )
                    kw2["initial_loss_scale_px"] = float(np.median(np.linalg.norm(r[ok] - cs.pixels[ok], axis=1)))
                res = joint_optimize(cs.points_lidar, cs.pixels, init, **kw2)
                e = calibration_errors(cs.truth, res.calibration)
                fails += int(e["rotation_deg"] > 0.1 or e["translation_cm"] > 0.5)
                its.append(res.summary.iterations)
            rows.append(
                (
                    f"±{100 * rel:.0f} % / {deg:.0f}° / {m} m, {100 * of:.0f} % outliers",
                    label,
                    fails,
                    float(np.mean(its)),
                )
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_joint.md")))
    ap.add_argument("--only", choices=["all", "timing"], default="all")
    args = ap.parse_args()

    cs = make_correspondences(n_points=args.points, seed=1)
    init = perturb_calibration(cs.truth, seed=2)
    lines = ["# Joint intrinsic+extrinsic solve: benchmark results", ""]
    lines.append(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible, "
        f"OMP/OPENBLAS threads {os.environ.get('OPENBLAS_NUM_THREADS')}; python {sys.version.split()[0]}, numpy {np.__version__}."
    )
    lines.append(
        f"Problem: KITTI-like camera 03 (1392×512, k1 = −0.36), {args.points} correspondences over 20 frames at 2–60 m, "
        "1 px noise, 30 % gross outliers uniform in the image; start: each intrinsic ±10 %, rotation 5°, translation 0.3 m off."
    )
    ie = calibration_errors(cs.truth, init)
    lines.append(
        f"Start errors: {ie['translation_cm']:.1f} cm, {ie['rotation_deg']:.2f}°, {ie['reprojection_px']:.1f} px."
    )
    lines.append("")

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines += [
        f"## 1. Solve time ({args.points} correspondences; load average {load:.1f} on this machine when run)",
        "",
        "| backend | wall min [s] | wall median [s] | CPU min [s] | work | t err [cm] | R err [°] | reproj [px] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, wmin, wmed, cmin, work, met in timing(cs, init, args.repeats):
        lines.append(
            f"| {name} | {wmin:.3f} | {wmed:.3f} | {cmin:.3f} | {work} | {met['translation_cm']:.4f} | "
            f"{met['rotation_deg']:.4f} | {met['reprojection_px']:.3f} |"
        )
    lines.append("")
    if args.only == "timing":
        text = "\n".join(lines) + "\n"
        print(text)
        if args.out != "-":
            atomic_write_text(args.out, text)
        return

    rows, _ = crb_study(cs, init)
    lines += ["## 2. Errors against the Cramér–Rao bound (Jacobian at the truth, true inliers, σ = 1 px)", ""]
    for label, err, sd, met, mb, maha, res in rows:
        lines.append(f"### {label}")
        lines.append("")
        lines.append(f"Solver: {res.summary}")
        lines.append("")
        lines.append("| parameter | error | CRB σ | |error| / σ | predicted σ (solver) |")
        lines.append("|---|---|---|---|---|")
        for i, n in enumerate(ALL):
            lines.append(
                f"| {n} [{UNITS[n]}] | {human(n, err[i]):+.4g} | {human(n, sd[i]):.4g} | {abs(err[i]) / sd[i]:.2f} | {human(n, res.std[n]):.4g} |"
            )
        lines.append("")
        lines.append(
            f"Mahalanobis distance² of the error under the CRB: {maha:.1f} (χ²(15): mean 15, 95 % quantile 25.0)."
        )
        lines.append("")
        lines.append("| measure | error | CRB RMS | 2×CRB | within |")
        lines.append("|---|---|---|---|---|")
        for key, unit in (("translation_cm", "cm"), ("rotation_deg", "°"), ("reprojection_px", "px")):
            ok = met[key] <= 2 * mb[key]
            lines.append(
                f"| {key} | {met[key]:.4f} {unit} | {mb[key]:.4f} | {2 * mb[key]:.4f} | {'yes' if ok else 'NO'} |"
            )
        lines.append("")

    spread, pred, bias = mc_study(args.draws, args.points)
    lines += [
        f"## 3. Predicted σ (covariance) against the spread over {args.draws} noise draws",
        "",
        "Same points, new noise, new outliers and a new ±10 % / 5° / 0.3 m start per draw; prior on.",
        "",
        "| parameter | spread σ | predicted σ | ratio pred/spread | mean error |",
        "|---|---|---|---|---|",
    ]
    for i, n in enumerate(ALL):
        lines.append(
            f"| {n} [{UNITS[n]}] | {human(n, spread[i]):.4g} | {human(n, pred[i]):.4g} | {pred[i] / spread[i]:.2f} | {human(n, bias[i]):+.3g} |"
        )
    ratio = pred / spread
    lines.append("")
    lines.append(f"Ratio range: {ratio.min():.2f} – {ratio.max():.2f} (goal: within 1/1.5 = 0.67 … 1.5).")
    lines.append("")
    lines += [
        "## 4. Convergence from random starts (5000 matches, 12 starts per row; failure: > 0.1° or > 0.5 cm)",
        "",
        "| start / outliers | loss-scale schedule | failures | mean iterations |",
        "|---|---|---|---|",
    ]
    for case, label, fails, its in robustness_study():
        lines.append(f"| {case} | {label} | {fails}/12 | {its:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out != "-":
        atomic_write_text(args.out, text)
        print(f"written {args.out}")


if __name__ == "__main__":
    main()
