"""Coupled iterative refinement (paper §II-E), one iteration per :meth:`Refinement.step`.

At each iteration every chosen frame's scan is projected with the current K, D, T; a
cascade stage predicts where each projected point really lies; one joint robust solve
over all frames' correspondences updates the parameters. Intrinsics are free for the
first ``n_intr`` iterations, then fixed, until ``n_total``.

Every step goes through a guard that is independent of the network: an update is
accepted only if it does not lower the edge alignment of the scans with the images
(:mod:`camlidar.alignment`, on the contours the current calibration's camera sees), if its
per-frame gains stand out of their noise (``guard_min_t``) and if the step lies within the
stage's training range. A stage whose correspondences make the overlay worse is skipped for
the next finer one, so refinement never leaves a result worse than its start by that measure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from camlidar import params
from camlidar.alignment import contours_seen, edge_scores, paired_gain_t, pooled_score, prepare_frames
from camlidar.config import RefineConfig
from camlidar.data.calibration import Calibration
from camlidar.errors import CamlidarError
from camlidar.geometry.transforms import matrix_to_rotvec, rotation_angle
from camlidar.optimize.joint import JointResult, joint_optimize
from camlidar.predictors import Predictor


def calibration_params(calib: Calibration) -> dict[str, float]:
    """Flat parameter dict in :mod:`camlidar.params` order (rotation vector in rad, translation in m)."""
    values = np.r_[calib.camera.params, matrix_to_rotvec(calib.T_cam_lidar[:3, :3]), calib.T_cam_lidar[:3, 3]]
    return params.as_dict(values)


def choose_stage(n_stages: int, last_change: tuple[float, float] | None,
                 stage_ranges: Sequence[tuple[float, float]]) -> int:
    """The finest stage whose training range still covers the current uncertainty.

    The uncertainty is measured by the last iteration's change of the extrinsic (degrees,
    metres): a step that large means the estimate may still be off by about as much. The
    stage never goes back to a coarser one, so refinement moves steadily down the cascade.
    """
    if last_change is None or n_stages == 1:
        return 0
    rot_deg, trans_m = last_change
    for s in range(n_stages - 1, -1, -1):
        r_max, t_max = stage_ranges[s]
        if 3.0 * rot_deg <= r_max and 3.0 * trans_m <= t_max:
            return s
    return 0


def init_uncertainty(report: dict) -> tuple[float, float] | None:
    """How far (degrees, metres) an initialization is expected to be off, from its report.

    When the SfM tracks were adjusted on the LiDAR surfaces the simulated benchmarks put it
    within about 0.5 deg and 10 cm (``benchmarks/results_init.md``): (0.5 deg, 5 cm) makes
    :func:`choose_stage` pick the finest stage covering three times that (1.5 deg, 15 cm),
    stage 2 of the shipped cascade. Otherwise nothing is known: the coarsest stage.
    """
    if report.get("structure", {}).get("used"):
        return (0.5, 0.05)
    return None


@dataclass
class IterationRecord:
    """What one refinement iteration did, and why its step was kept or refused."""

    iteration: int
    stage: int  # 1-based, as shown to users
    free: tuple[str, ...]  # the parameters the solve was free to move (camlidar.params names)
    accepted: bool
    verdict: str  # "accepted" or "refused: <reason>"
    edge_alignment: float  # pooled edge score of the proposed step
    edge_gain_t: float  # paired t of its per-frame gains
    params: dict[str, float]  # the calibration after the iteration (the kept one)
    T_cam_lidar: list[list[float]]
    correspondences: int
    inliers: int
    cost_initial: float
    cost_final: float
    change_rot_deg: float  # size of the proposed step
    change_trans_m: float
    step_within_stage_range: bool
    seconds_predict: float
    seconds: float

    @property
    def free_name(self) -> str:
        return params.describe(self.free)

    def to_dict(self) -> dict[str, Any]:
        """The log.json form: ``free`` as a group name or a '+' list."""
        return {**asdict(self), "free": self.free_name}


# Fewer correspondences than this over all frames: the scans do not overlap the images.
MIN_CORRESPONDENCES = 30


class NoOverlapError(CamlidarError):
    """The scans do not project into the images under the calibration the refinement is at."""

    def __init__(self, count: int, iteration: int) -> None:
        self.count, self.iteration = count, iteration
        super().__init__(f"only {count} correspondences at iteration {iteration}: the scans do not project into "
                         "the images under the current calibration (check the initial guess or the --camera choice)")


@dataclass
class RefineResult:
    calibration: Calibration
    std: dict[str, float]
    covariance: np.ndarray
    iterations: list[IterationRecord]
    residuals_px: np.ndarray
    inliers: np.ndarray
    warnings: list[str]
    converged_early: bool
    joint: JointResult | None = None  # the last accepted solve; none accepted: the last matches at the kept calibration
    edge_alignment: tuple[float, float] = (float("nan"), float("nan"))  # before, after


def unrefined(calib: Calibration, why: str) -> RefineResult:
    """The result of a refinement that could not run (no correspondences): ``calib`` as it was,
    no iteration, no solve, and so no formal sigma (the assessment gives what the edges do)."""
    return RefineResult(calibration=calib, std={}, covariance=np.zeros((0, 0)), iterations=[],
                        residuals_px=np.zeros(0), inliers=np.zeros(0, dtype=bool), warnings=[why],
                        converged_early=False)


@dataclass(frozen=True)
class LensProblem:
    """Why a joint solve's lens was not taken: ``kind`` "implausible" (``figure``: the camera's
    plausibility problems) or "step" (``figure``: the largest relative step of fx, fy, cx, cy;
    ``limit``: the stage's training range)."""

    kind: str
    figure: str
    limit: str = ""


def lens_kept_warnings(kept: list[tuple[int, LensProblem]]) -> list[str]:
    """One line for every iteration whose solve's lens the refinement did not take (it moved the
    extrinsic alone instead): a refinement of the untrained cascade refuses the lens in most of
    its iterations (simulated van rig, benchmarks/bench_real.py s43: 5 of 5), and one warning a
    time said the same five times."""
    if not kept:
        return []
    parts = []
    for kind in ("implausible", "step"):
        items = [(it, p) for it, p in kept if p.kind == kind]
        if not items:
            continue
        its = ", ".join(str(it) for it, _ in items)
        label = f"iteration{'s' if len(items) > 1 else ''} {its}"
        if kind == "implausible":
            parts.append(f"{label}: an implausible lens (" + "; ".join(dict.fromkeys(p.figure for _, p in items)) + ")")
        else:
            limits = " or ".join(dict.fromkeys(p.limit for _, p in items))
            parts.append(f"{label}: a step of {', '.join(p.figure for _, p in items)} in fx, fy, cx or cy, beyond "
                         f"1.5x the stage's {limits} training range")
    which = "those iterations" if len(kept) > 1 else "that iteration"
    return [f"the joint solve's lens was not taken ({'; '.join(parts)}): {which} moved the extrinsic alone"]


@dataclass
class _Solve:
    """One iteration's correspondences and the joint solve's proposal from them."""

    points: np.ndarray
    pixels: np.ndarray
    weights: np.ndarray
    free: str | list[str]
    result: JointResult
    seconds_predict: float


@dataclass
class _Judgement:
    verdict: str
    score: float
    scores: Any
    gain_t: float
    d_rot: float
    d_trans: float
    in_range: bool


class Refinement:
    """The coupled loop's state in one object; :meth:`step` runs one iteration.

    ``predictor`` (:mod:`camlidar.predictors`) gives the correspondences, its stages' training
    ranges, the parameters each stage can determine and the lens range it was trained on.
    ``init_uncertainty`` (degrees, metres): how far the initialization may be off; it picks the
    first stage as a step of that size would (None: the coarsest stage).
    """

    def __init__(self, images: Sequence[np.ndarray], scans: Sequence[np.ndarray], init: Calibration,
                 predictor: Predictor, config: RefineConfig | None = None,
                 init_uncertainty: tuple[float, float] | None = None):
        self.images, self.scans, self.predictor = images, scans, predictor
        self.config = config or RefineConfig()
        self.calibration = Calibration(init.camera, init.T_cam_lidar.copy())
        self.rng = np.random.default_rng(self.config.seed)
        self.iterations: list[IterationRecord] = []
        self.warnings: list[str] = []
        self.lens_kept: list[tuple[int, LensProblem]] = []  # (iteration, why): the solve's lens not taken
        self.last_change = init_uncertainty
        self.stage = 0
        self.pp_center = init.camera.params[2:4].copy()  # the paper anchors the prior at the initialization
        self.last_solve: _Solve | None = None
        self.accepted: JointResult | None = None
        self.converged_early = False
        self.done = False
        self.rejected_in_row = 0
        guard = self.config.guard
        self.align_frames = prepare_frames(images, scans) if guard else []
        # The contours the current calibration's camera sees: a step is judged on these, for it and
        # for the current calibration alike (the same points compared).
        self.seen = contours_seen(self.align_frames, self.calibration) if guard else []
        self.scores = edge_scores(self.align_frames, self.calibration, self.seen) if guard else None
        self.score = pooled_score(self.scores) if guard else float("nan")
        self.score_initial = self.best_score = self.score

    def run(self, progress: Callable[[IterationRecord], None] | None = None) -> RefineResult:
        """Iterate until ``n_total`` iterations or convergence; ``progress`` sees every record."""
        while not self.done:
            try:
                record = self.step()
            except NoOverlapError as e:
                if not self.iterations:
                    raise  # the calibration it started from: the caller's to judge
                self.warnings.append(f"{e}: the refinement stopped there")
                break
            if progress:
                progress(record)
        return self.result()

    def step(self) -> IterationRecord:
        """One iteration: predict, solve, judge the step, keep it or not."""
        cfg = self.config
        it = len(self.iterations)
        t0 = time.perf_counter()
        self.stage = max(self.stage, choose_stage(self.predictor.n_stages, self.last_change, self.predictor.ranges))
        solve = self._solve(it)
        judged = self._judge(solve.result.calibration)
        accept = judged.verdict == "accepted"
        if accept:
            self.calibration = Calibration(solve.result.calibration.camera, solve.result.calibration.T_cam_lidar)
            self.score = judged.score
            if self.config.guard:  # the next step is judged on the contours this calibration sees
                self.seen = contours_seen(self.align_frames, self.calibration)
                self.scores = edge_scores(self.align_frames, self.calibration, self.seen)
            self.best_score = max(self.best_score, judged.score)
            self.accepted = solve.result
            self.last_change = (judged.d_rot, judged.d_trans)
            self.rejected_in_row = 0
        else:
            self.rejected_in_row += 1
            if self.stage < self.predictor.n_stages - 1:
                self.stage += 1  # this stage's matches do not help here: try the finer one
        record = self._record(it, solve, judged, accept, t0)
        self.iterations.append(record)
        last_stage = self.stage == self.predictor.n_stages - 1
        converged = (accept and it >= cfg.n_intr and last_stage and judged.d_rot < cfg.converge_rot_deg
                     and judged.d_trans < cfg.converge_trans_m)
        stuck = self.rejected_in_row >= 2 and last_stage
        self.converged_early = (converged or stuck) and it + 1 < cfg.n_total
        self.done = converged or stuck or it + 1 >= cfg.n_total
        return record

    def result(self) -> RefineResult:
        """The refinement's outcome so far (the uncertainty of the calibration it keeps)."""
        if self.last_solve is None:
            raise CamlidarError("the refinement ran no iteration")
        warnings = lens_kept_warnings(self.lens_kept) + list(self.warnings)
        if self.accepted is None:
            warnings.append("no refinement step improved the edge alignment of the scans with the images: the "
                            "result is the initialization (the correspondence network may not suit these images)")
        final = self.accepted if self.accepted is not None else self.statistics_at_kept()
        obs = getattr(final, "observability", None) or {}
        warnings.extend(obs.get("warnings", []) if isinstance(obs, dict) else [])
        return RefineResult(
            calibration=self.calibration,
            std=dict(final.std),
            covariance=np.asarray(final.covariance),
            iterations=list(self.iterations),
            residuals_px=np.linalg.norm(final.residuals, axis=1),
            inliers=np.asarray(final.inliers),
            warnings=warnings,
            converged_early=self.converged_early,
            joint=final,
            edge_alignment=(self.score_initial, self.score),
        )

    def statistics_at_kept(self) -> JointResult:
        """The last iteration's correspondences evaluated at the calibration kept, without a step:
        with every step refused, the sigma, residuals and inliers that go with the output. Before,
        they were the refused solve's (6 of the 7 no-guess drives of results_real.md), figures of a
        calibration that was not written."""
        s = self.last_solve
        return joint_optimize(s.points, s.pixels, self.calibration, free=s.free, max_iterations=0,
                              **self._solve_options(s.weights))

    def _solve_options(self, weights: np.ndarray) -> dict[str, Any]:
        """The joint solve's settings from the config, the same for every solve of the refinement."""
        cfg = self.config
        return dict(weights=weights, loss_scale_px=cfg.loss_scale_px, pp_prior_sigma_px=cfg.pp_prior_sigma_px,
                    pp_prior_center=self.pp_center)

    # ------------------------------------------------------------------ the steps of one iteration
    def _correspondences(self, it: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        per_frame = self.predictor(self.images, self.scans, self.calibration, self.stage)
        cap = self.config.max_points_per_frame
        pts, pix, conf = [], [], []
        for p, u, c in per_frame:
            if len(p) > cap:
                keep = self.rng.choice(len(p), cap, replace=False)
                p, u, c = p[keep], u[keep], c[keep]
            pts.append(p)
            pix.append(u)
            conf.append(c)
        points = np.concatenate(pts) if pts else np.zeros((0, 3))
        if len(points) < MIN_CORRESPONDENCES:
            raise NoOverlapError(len(points), it + 1)
        return points, np.concatenate(pix), np.concatenate(conf)

    def _solve(self, it: int) -> _Solve:
        cfg = self.config
        t0 = time.perf_counter()
        points, pixels, weights = self._correspondences(it)
        t_pred = time.perf_counter() - t0
        free: str | list[str] = "all" if it < cfg.n_intr else "extrinsics"
        stage_free = self.predictor.free[self.stage] if self.predictor.free is not None else None
        if stage_free is not None:
            free = list(stage_free)
        kwargs = self._solve_options(weights)
        result = joint_optimize(points, pixels, self.calibration, free=free, **kwargs)
        problem = self._lens_problem(free, result.calibration)
        if problem is not None:
            self.lens_kept.append((it + 1, problem))
            free = "extrinsics"
            result = joint_optimize(points, pixels, self.calibration, free=free, **kwargs)
        self.last_solve = _Solve(points, pixels, weights, free, result, t_pred)
        return self.last_solve

    def _lens_problem(self, free: str | list[str], new: Calibration) -> LensProblem | None:
        """Why the solve's lens is not to be trusted, or None."""
        if free != "all":
            return None
        if not new.camera.is_plausible():
            # Correspondences that pull the lens into folding inside the image are not to be
            # trusted for the intrinsics: keep the lens, move only the extrinsic this time.
            return LensProblem("implausible", "; ".join(new.camera.plausibility()))
        fractions = self.predictor.intrinsics
        if fractions is not None and self.config.guard:
            # As for the extrinsic: a stage trained on lenses +-frac off cannot have found a larger
            # correction (seen on the real KITTI drive: fy 900 -> 409 px in one step of the 10 %
            # stage, the edge score up, the re-projection error 17 -> 134 px).
            old = self.calibration.camera.params[:4]
            lens_step = float(np.max(np.abs(new.camera.params[:4] / old - 1.0)))
            if lens_step > 1.5 * fractions[self.stage]:
                return LensProblem("step", f"{100 * lens_step:.0f} %", f"+-{100 * fractions[self.stage]:.0f} %")
        return None

    def _judge(self, new: Calibration) -> _Judgement:
        cfg, old = self.config, self.calibration
        d_rot = math.degrees(rotation_angle(old.T_cam_lidar[:3, :3].T @ new.T_cam_lidar[:3, :3]))
        d_trans = float(np.linalg.norm(new.T_cam_lidar[:3, 3] - old.T_cam_lidar[:3, 3]))
        new_scores = edge_scores(self.align_frames, new, self.seen) if cfg.guard else None
        new_score = pooled_score(new_scores) if cfg.guard else float("nan")
        gain_t = paired_gain_t(self.scores, new_scores) if cfg.guard else float("nan")
        # Against the best score so far, not the last one: small allowed losses must not add
        # up over the iterations (seen with the edge matcher: -1.5 % over 11 accepted steps).
        score_kept = new_score >= self.best_score * (1.0 - cfg.guard_tolerance)
        significant = cfg.guard_min_t is None or not np.isfinite(gain_t) or gain_t >= cfg.guard_min_t
        # A stage trained on errors up to (r_max, t_max) cannot have found a larger correction:
        # a step beyond 1.5x its range comes from bad matches, whatever the edges say (seen in
        # the demo: a 1.8 deg step by the 0.5 deg stage, edge score up 0.7 %, rotation error x4).
        r_max, t_max = self.predictor.ranges[self.stage]
        in_range = d_rot <= 1.5 * r_max and d_trans <= 1.5 * t_max
        if not cfg.guard:
            verdict = "accepted"
        elif not in_range:
            verdict = "refused: step beyond the stage's range"
        elif not score_kept:
            verdict = "refused: edge alignment fell"
        elif not significant:
            verdict = f"refused: edge gain within its noise (t = {gain_t:.1f})"
        else:
            verdict = "accepted"
        return _Judgement(verdict, new_score, new_scores, gain_t, d_rot, d_trans, in_range)

    def _record(self, it: int, solve: _Solve, judged: _Judgement, accept: bool, t0: float) -> IterationRecord:
        summary = solve.result.summary
        summary = summary if isinstance(summary, dict) else asdict(summary)
        free = params.expand(solve.free)
        return IterationRecord(
            iteration=it + 1,
            stage=self.stage + 1,
            free=tuple(free),
            accepted=bool(accept),
            verdict=judged.verdict,
            edge_alignment=judged.score,
            edge_gain_t=judged.gain_t,
            params=calibration_params(self.calibration),
            T_cam_lidar=self.calibration.T_cam_lidar.tolist(),
            correspondences=int(len(solve.points)),
            inliers=int(np.count_nonzero(solve.result.inliers)),
            cost_initial=float(summary.get("initial_cost", float("nan"))),
            cost_final=float(summary.get("final_cost", float("nan"))),
            change_rot_deg=judged.d_rot,
            change_trans_m=judged.d_trans,
            step_within_stage_range=bool(judged.in_range),
            seconds_predict=solve.seconds_predict,
            seconds=time.perf_counter() - t0,
        )


def progress_line(record: IterationRecord, n_total: int) -> str:
    """One line for a progress bar: the iteration, its matches and step, and a refusal's reason."""
    return (f"iteration {record.iteration}/{n_total} stage {record.stage} ({record.free_name}): "
            f"{record.correspondences} matches, step {record.change_rot_deg:.3f} deg / "
            f"{100 * record.change_trans_m:.2f} cm" + ("" if record.accepted else f" — {record.verdict}"))

