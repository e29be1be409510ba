"""How far a calibration can be trusted: uncertainty, what is not determined, and a verdict.

The least-squares covariance of the final solve sees only the noise of its correspondences:
on every drive measured it was 38-620x smaller than the error (issue #22). The evidence here
is what the fit did not optimise: the edge probe (:mod:`camlidar.trust.edge_probe`) on
frames the refinement did not use. Where the contours of those frames meet the image edges
best tells, per direction, how far the calibration is off (the *offset*) and how well the
frames agree on it (the bootstrap *spread*); a direction along which the agreement does not
change is not determined by these frames.

- **Uncertainty** (1 sigma, the units of ``uncertainty_1sigma``): per rotation and
  translation component sqrt(formal^2 + spread^2 + offset^2 + resolution^2): an offset the
  held-out frames show is error the fit did not see, and the probe does not resolve less than
  :data:`RESOLUTION_PX` of contour motion along a direction. The focal lengths take the probe's common focal
  direction; the principal point, which moves the image as a rotation does, takes the
  rotation's pixel equivalent (f times its sigma) beside its own formal sigma. The
  distortion has none (``None``): the contours do not resolve it, and the final solve's own
  sigma was up to 55x smaller than its error where it was checked. Nor has a direction the
  held-out edges do not see (:data:`UNSEEN`). A component without a sigma is ``None`` with a
  reason in ``not_determined``.
- **Verdict**: ``failed`` when the held-out frames clearly prefer a calibration beyond the
  limits (:data:`FAIL_LIMITS`), ``good`` when even the offset plus twice its spread is
  within :data:`GOOD_LIMITS` with every direction seen and nothing in the run's own record
  against it, ``uncertain`` otherwise. Limits follow the issue's line: no ``good`` for a
  result worse than 5 cm, 0.5 deg or 5 px.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from camlidar import params
from camlidar.data.calibration import Calibration
from camlidar.errors import Concern
from camlidar.frames import spread_frames
from camlidar.trust.edge_probe import DIRECTIONS, MIN_FRAMES, ProbeFrame, ProbeResult, prepare, probe

# (translation m, rotation deg, contour shift px)
GOOD_LIMITS = (0.05, 0.5, 5.0)
# Beyond these the held-out frames' preferred calibration is a different one. Wider than the
# good limits: at the ground truth of KITTI drive 0009 the probe's maximum lies 4 cm / 0.1 deg /
# 1.8 px away (the contours and edges of real scenes do not meet exactly), so a result must
# be clearly beyond that to be called failed.
FAIL_LIMITS = (0.10, 1.0, 8.0)
# What the edges resolve on real scenes, per direction, in pixels of mean contour motion: at the
# ground truth of KITTI drive 0009 the probe's maximum lies 0.25-1 px away along each direction,
# the same on the drive's even and odd frames (so a bias, not noise: a scan's contours are wider
# than its objects by about one beam, which reads as +0.3 % focal length and 4 cm forward). The
# verdict counts only offsets beyond it; the uncertainty keeps them whole.
RESOLUTION_PX = 1.0
FAIL_MIN_T = 3.0  # the preferred calibration's per-frame gains must stand out (paired t)
# The contours must meet the edges better than by chance (edge_probe.chance_agreement: paired t
# over the frames). Measured on 12 frames each: ground truths of 11 drives (KITTI 0000, 0009,
# 0009 re-imaged, 8 simulated) t 9.9-49.8; results 174 deg off t 2.2 and 16 deg off t -1.7;
# results 1-2.6 m off with the rotation within 3 deg still 4.7-17 (the edges of near and far
# objects then still line up in part: those are left to the rules above).
CHANCE_MIN_T = 4.0
CHANCE_MIN_FRAMES = 6  # fewer: a ground truth's t (2.9-14 per square root of a frame) can fall below it
LENS_GOOD_SIGMAS = 1.5  # good needs the lens's sigma (px) times this within the 5 px
MAX_PROBE_FRAMES = 20  # held-out frames probed: ~10 s on one core with the bootstrap
BOOTSTRAP = 20


@dataclass
class Verdict:
    status: str
    reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"status": self.status, "reasons": list(self.reasons)}


@dataclass
class Assessment:
    """What a calibration's trust rests on, as written beside it."""

    verdict: Verdict
    estimated_error: dict[str, float | None]  # translation_m, rotation_deg, reprojection_px; None: not seen
    uncertainty: dict[str, float | None]  # params.ALL: 1 sigma, None where not determined
    not_determined: dict[str, str]
    held: list[str]
    frames: list[int]  # the held-out frames probed
    probe: ProbeResult

    def calibration_extras(self) -> dict:
        """The blocks of ``calibration.yaml`` / ``check.yaml``."""
        return {
            "uncertainty_1sigma": {"units": params.UNITS_NOTE, **self.uncertainty},
            "not_determined": dict(self.not_determined),
            "held": list(self.held),
            "verdict": self.verdict.to_dict(),
            "estimated_error": plain_estimate(self.estimated_error),
        }

    def to_dict(self) -> dict:
        return {**self.calibration_extras(), "frames": self.frames, "probe": self.probe.to_dict()}


def held_out_frames(n_available: int, used: Sequence[int], n: int = MAX_PROBE_FRAMES) -> list[int]:
    """Up to ``n`` frames the refinement did not use, spread over the drive (all frames when
    every frame was used: the probe then is not independent, which the verdict says)."""
    rest = [i for i in range(n_available) if i not in set(used)]
    pool = rest if len(rest) >= 3 else list(range(n_available))
    return [pool[i] for i in spread_frames(len(pool), n)]


def estimated_error(pr: ProbeResult) -> dict[str, float | None]:
    """Where the held-out edges would move the calibration: the translation and the rotation over
    the directions they see, the contour shift; None for a figure none of whose directions they
    see. Along an unseen direction the offset is wherever the search happened to stop, not a
    measurement: KITTI 0000's no-guess result (28.6 cm, 20 deg off, every direction unseen) was
    written "estimated error 0.0 cm, 10.50 deg, contours 114.5 px"."""
    o, seen = pr.offset, pr.seen

    def norm(keys: Sequence[str]) -> float | None:
        ks = [k for k in keys if seen[k]]
        return math.sqrt(sum(o[k] ** 2 for k in ks)) if ks else None

    rot = norm(params.ROTATION)
    return {
        "translation_m": norm(params.TRANSLATION),
        "rotation_deg": None if rot is None else math.degrees(rot),
        "reprojection_px": float(pr.shift_px) if any(seen.values()) else None,
    }


def plain_estimate(est: Mapping[str, float | None]) -> dict[str, float | None]:
    """An estimated error as YAML writes it (floats, None kept: "not measured")."""
    return {k: None if v is None else float(v) for k, v in est.items()}


def _upper(pr: ProbeResult) -> tuple[float, float]:
    """Translation (m) and rotation (deg): per component the offset beyond the resolution plus
    twice its spread."""
    def up(keys):
        return math.sqrt(sum((max(0.0, abs(pr.offset[k]) - RESOLUTION_PX * pr.units[k])
                              + 2 * _finite(pr.spread[k])) ** 2 for k in keys))
    return up(("tx", "ty", "tz")), math.degrees(up(("rx", "ry", "rz")))


def _finite(v: float) -> float:
    return float(v) if v is not None and math.isfinite(v) else 0.0


NO_CONTOURS = "no held-out frame shows LiDAR contours in the image"
# A direction the held-out edges do not see has no sigma from them: the probe's offset along it
# is where a flat profile happened to peak, and the solve's own sigma is no error bar (KITTI 0000
# with no guess, its contours at chance level: rx, ry, rz "1 sigma" 3.1, 9.6, 4.2 deg and fx
# 232 px, of a result 20 deg and 85 px off; formal rotation sigmas 0.07-0.12 deg where the
# rotation was 0.2-2.4 deg off, see camlidar.init.surface_priors).
UNSEEN = ("its uncertainty is not measured: moving it 3 px does not change how the LiDAR contours of the "
          "held-out frames meet the image edges")


def uncertainty(calib: Calibration, pr: ProbeResult, formal: dict[str, float] | None,
                unclaimed_translation: Sequence[str] = (), pp_unsplit_px: float | None = None,
                halves_rotation_deg: float | None = None) -> tuple[dict[str, float | None], dict[str, str]]:
    """1 sigma per parameter and the map of those not determined (see the module's text).

    ``pp_unsplit_px``: on a drive that does not tell the principal point from the rotation
    (no turns), the principal point's prior sigma: the principal point is then not
    determined, and the pitch and yaw carry that prior's rotation equivalent (KITTI drive
    0009: cy 17.5 px off with the pitch 1.3 deg off the other way, the image within 2 px).
    ``halves_rotation_deg``: how far apart the initialization's halves of the drive put the
    rotation (its surface adjustment on each half): half of it joins every rotation component
    and, as pixels, the principal point. The edges see only the sum of a rotation and a
    principal-point error, and a turning drive splits the two no better than its halves agree
    (simulated s-curve, seed 54: cx 5.5 px and yaw 0.35 deg off together, the halves 0.59 deg
    apart, the edges' offset 0.1 deg).
    """
    # No sigma at all: no solve ran (camlidar check; a refinement that could not start), so none
    # held a parameter either (a solve gives its free extrinsic's sigma at least).
    solved = bool(formal)
    formal = formal or {}
    out: dict[str, float | None] = {}
    nd: dict[str, str] = {}

    def probe_part(k: str) -> float:
        # The probe's own resolution too: where its maximum happens to lie on the calibration
        # (offset 0, the bootstrap on the same grid point) its spread alone fell 3.2-6.5x short of
        # the error (benchmarks/results_real.md, session 28: 8 of 57 components beyond 3 sigma, 0 with it).
        return math.hypot(pr.offset[k], _finite(pr.spread[k]), RESOLUTION_PX * _finite(pr.units.get(k)))

    def unseen(k: str) -> str:
        # No contours in view (an infinite profile): the probe measured nothing at all (KITTI 0000
        # with XFeat's SfM, 119 deg off, once had rz 1-sigma 0.0 for it).
        return NO_CONTOURS if not math.isfinite(pr.profile_t[k]) else UNSEEN

    for k in params.ROTATION + params.TRANSLATION:
        if not pr.seen[k]:
            out[k] = None
            nd[k] = ("neither the drive's motion nor the edges of the held-out frames fix it (no turns, and "
                     "moving it 3 px does not change how the LiDAR contours meet the image edges)"
                     if k in unclaimed_translation else unseen(k))
            continue
        out[k] = math.hypot(_finite(formal.get(k, 0.0)), probe_part(k))
    cam = calib.camera
    if halves_rotation_deg:
        split = 0.5 * math.radians(halves_rotation_deg)
        for k in params.ROTATION:
            if out.get(k) is not None:
                out[k] = math.hypot(out[k], split)
    if pp_unsplit_px is not None:
        for rot, f in ((params.PP_ROTATION["cx"], cam.fx), (params.PP_ROTATION["cy"], cam.fy)):
            if out.get(rot) is not None:
                out[rot] = math.hypot(out[rot], pp_unsplit_px / f)
    f_rel = probe_part("f")
    # The edges see a common focal change only; fx and fy apart by more than their sigma put
    # one of them that far off (square pixels are the rule: simulated drives fy 2-3 px off
    # with fx within 0.8 px, fx - fy ~ 2 px).
    aspect = abs(cam.fx - cam.fy)
    for k, f in (("fx", cam.fx), ("fy", cam.fy)):
        if not pr.seen["f"]:
            out[k], nd[k] = None, unseen("f")
            continue
        out[k] = math.hypot(_finite(formal.get(k, 0.0)), f * f_rel, aspect)
    # A principal-point error moves the image as a rotation about the other axis does.
    for k, f in (("cx", cam.fx), ("cy", cam.fy)):
        rot = params.PP_ROTATION[k]
        rot_s = out.get(rot)
        out[k] = math.hypot(_finite(formal.get(k, 0.0)), f * rot_s) if rot_s is not None else None
        if rot_s is None:
            nd[k] = f"not told from the rotation {rot}, which is not determined"
        elif pp_unsplit_px is not None:
            out[k] = None
            nd[k] = (f"a drive without turns does not tell it from the rotation {rot} (both move the image alike): "
                     f"only their sum is checked, by the edges")
    for k in params.DISTORTION:
        f = _finite(formal.get(k, 0.0))
        # The edges do not resolve the distortion, and the final solve's own sigma, the only other
        # figure, was no error bar: on the drives measured 14 of 20 freed coefficients were 3.3-55
        # sigma off (benchmarks/results_real.md, session 31: KITTI 0009 p1 -0.00254 +- 0.00005, true 0;
        # simulated straight s41; with turns, the wide lens of t58 and the pinhole of t64).
        out[k] = None
        if not solved:
            nd[k] = "its uncertainty is not measured: the edges do not resolve it"
        elif f <= 0:
            nd[k] = "held at the initialization's value in the final solve: its uncertainty is not measured"
        else:
            nd[k] = (f"its uncertainty is not measured: the edges do not resolve it, and the final solve's own "
                     f"1 sigma ({f:.2g}) was up to 55x smaller than the error where it was checked")
            if pp_unsplit_px is not None:
                # The valley's third partner (a yaw with cx, a pitch with cy, and the lens terms
                # that take up what the shift leaves: benchmarks/results_valley.md).
                nd[k] += "; it changes with the principal point, which this drive does not determine"
    return out, nd


def lens_sigma_px(calib: Calibration, unc: dict[str, float | None]) -> float | None:
    """The lens's 1 sigma as image motion (px): the principal point's, and the focal lengths' at
    a quarter of the image from its centre (the typical point of the lens error's pixel grid);
    None where one of them is not determined."""
    if any(unc.get(k) is None for k in ("fx", "fy", "cx", "cy")):
        return None
    cam = calib.camera
    return math.hypot(unc["cx"], unc["cy"], unc["fx"] * 0.25 * cam.width / cam.fx,
                      unc["fy"] * 0.25 * cam.height / cam.fy)


def verdict(pr: ProbeResult, *, independent: bool = True, not_determined: dict[str, str] | None = None,
            concerns: Sequence[str] = (), frames_are: str = "the fit did not use",
            lens_px: float | None = None, n_probed: int | None = None) -> Verdict:
    """good / uncertain / failed from the probe and the run's own concerns (see the module's text).

    ``n_probed``: the frames the probe was given. When none of at least 3 shows a LiDAR contour
    inside the image, the calibration points the camera away from the scans: failed, not an
    absence of evidence (KITTI 0000 with XFeat's SfM ended so, 0 correspondences; a camera turned
    90 deg up on KITTI 0009 was `uncertain` with an estimated error of 0.0 cm and 0.00 deg)."""
    est = estimated_error(pr)
    t_up, r_up = _upper(pr)
    reasons: list[str] = []
    dependent = [] if independent else ["fewer than 3 frames were left out of the fit: the edges were checked on "
                                        "frames it used"]
    if pr.n_frames == 0 and n_probed is not None and n_probed >= MIN_FRAMES:
        return Verdict("failed", [f"on none of the {n_probed} frames {frames_are} does a LiDAR contour fall inside "
                                  "the image: the calibration points the camera away from the scans (a camera and "
                                  "a LiDAR that share no view cannot be calibrated or checked here)", *concerns])
    if pr.n_frames < MIN_FRAMES:
        return Verdict("uncertain", [*pr.notes, *concerns] or ["too few frames with LiDAR contours in the image"])
    ch_t = pr.chance.get("t", float("nan"))
    if math.isfinite(ch_t) and ch_t < CHANCE_MIN_T and pr.chance.get("frames", 0) >= CHANCE_MIN_FRAMES:
        reasons.append(f"on {pr.chance['frames']} frames {frames_are}, the LiDAR contours meet the image edges no "
                       f"better than turned 3-10 deg away (edge strength {pr.chance['score']:.3f} against "
                       f"{pr.chance['chance']:.3f} by chance, paired t {ch_t:.1f}): the calibration lines nothing up")
        return Verdict("failed", reasons + dependent + list(concerns))
    clear = math.isfinite(pr.gain_t) and pr.gain_t >= FAIL_MIN_T
    measured = (("translation", est["translation_m"], 100, FAIL_LIMITS[0] * 100, "cm", 1),
                ("rotation", est["rotation_deg"], 1, FAIL_LIMITS[1], "deg", 2),
                ("contour shift", est["reprojection_px"], 1, FAIL_LIMITS[2], "px", 1))
    beyond = [f"{name} {scale * val:.{nd}f} {unit} (limit {lim:g})"
              for name, val, scale, lim, unit, nd in measured if val is not None and scale * val > lim]
    if clear and beyond:
        reasons.append(f"on {pr.n_frames} frames {frames_are}, the LiDAR contours meet the image edges clearly "
                       f"better (paired t {pr.gain_t:.1f}) with a calibration off from this one by "
                       + ", ".join(beyond))
        return Verdict("failed", reasons + dependent + list(concerns))
    if t_up > GOOD_LIMITS[0]:
        reasons.append(f"the held-out frames put the translation within {100 * t_up:.1f} cm only (2 sigma)")
    if r_up > GOOD_LIMITS[1]:
        reasons.append(f"the held-out frames put the rotation within {r_up:.2f} deg only (2 sigma)")
    if est["reprojection_px"] is not None and est["reprojection_px"] > GOOD_LIMITS[2]:
        reasons.append(f"the LiDAR contours meet the image edges best {est['reprojection_px']:.1f} px away on the "
                       "held-out frames")
    if lens_px is not None and LENS_GOOD_SIGMAS * lens_px > GOOD_LIMITS[2]:
        reasons.append(f"the lens is known to {lens_px:.1f} px (1 sigma) only")
    unseen = [k for k in DIRECTIONS if not pr.seen[k]]
    if unseen:
        reasons.append("the held-out frames' edges do not determine " + ", ".join(unseen))
    # The distortion's own sigma is not what the verdict rests on: the edges check the lens's
    # effect on the image as a whole (the focal direction and the contour shift).
    nd_checked = sorted(k for k in (not_determined or {}) if k not in params.DISTORTION)
    if nd_checked:
        reasons.append("not determined: " + ", ".join(nd_checked))
    reasons += dependent + list(concerns)
    return Verdict("uncertain" if reasons else "good", reasons)


def assess(images: Sequence[np.ndarray], scans: Sequence[np.ndarray], calib: Calibration, *,
           frames: Sequence[int], formal: dict[str, float] | None = None, independent: bool = True,
           unclaimed_translation: Sequence[str] = (), concerns: Sequence[str] = (),
           held: Sequence[str] = (), seed: int = 0, frames_are: str = "the fit did not use",
           pp_unsplit_px: float | None = None, halves_rotation_deg: float | None = None,
           probe_result: ProbeResult | None = None,
           probe_frames: Sequence[ProbeFrame] | None = None,
           declared_not_determined: Mapping[str, str] | None = None) -> Assessment:
    """The assessment of ``calib`` on these frames' images and (motion-compensated) scans
    (``probe_result``: the probe of these already, e.g. kept by a benchmark; ``probe_frames``:
    these frames already prepared for the probe).

    ``declared_not_determined``: the components the calibration's own run found not determined
    (its ``not_determined`` block; ``check`` passes it). Those the probe has no direction for,
    the principal point apart from the rotation, stay so: the edges see only their sum. Without
    this, ``check`` of calibrate's own KITTI 0009 result said `good` (estimated 0.08 deg) where
    calibrate had said `uncertain`, not determined: cx, cy (the result 0.43 deg and 5.6 px off).
    """
    if probe_result is None:
        pf = probe_frames if probe_frames is not None else prepare(images, scans, seed=seed)
        probe_result = probe(pf, calib, bootstrap=BOOTSTRAP, seed=seed)
    pr = probe_result
    unc, nd = uncertainty(calib, pr, formal, unclaimed_translation, pp_unsplit_px, halves_rotation_deg)
    for k, why in (declared_not_determined or {}).items():
        if k in params.PP_ROTATION and k not in nd:
            unc[k], nd[k] = None, f"{why} (the calibration's own run found it so; the edges cannot split it)"
    for k in held:
        unc[k] = 0.0
        nd.pop(k, None)
    lens_px = lens_sigma_px(calib, unc) if formal is not None else None
    n_probed = len(probe_frames) if probe_frames is not None else len(frames)
    v = verdict(pr, independent=independent, not_determined=nd, concerns=concerns, frames_are=frames_are,
                lens_px=lens_px, n_probed=n_probed)
    # Without frames that show contours the probe measured nothing: no estimate, not one of 0.
    est = estimated_error(pr) if pr.n_frames >= MIN_FRAMES else {}
    return Assessment(v, est, unc, nd, list(held), list(frames), pr)


def concerns_from(warnings: Sequence[str]) -> list[str]:
    """The warnings that put the run's result in doubt on their own (see camlidar.errors.Concern)."""
    return [w for w in warnings if isinstance(w, Concern)]


def unclaimed_translation(init_report: dict) -> list[str]:
    """Translation components (tx, ty, tz) neither the motion nor the surfaces claimed."""
    st = init_report.get("structure") or {}
    claimed = st.get("translation_claimed") if st.get("used") else None
    if claimed is None:
        claimed = (init_report.get("hand_eye") or {}).get("translation_claimed")
    if claimed is None:  # a user's --init: nothing was estimated
        return []
    return [k for k, c in zip(params.TRANSLATION, claimed) if not c]


def pp_unsplit(init_report: dict, pp_prior_sigma_px: float | None, camera) -> float | None:
    """The principal point's prior sigma when the drive had no turns to split it from the rotation."""
    from camlidar.init.handeye import STRAIGHT_MAX_ROT_DEG

    div = (init_report.get("hand_eye") or {}).get("diversity") or {}
    if "max_rotation_deg" not in div or div["max_rotation_deg"] >= STRAIGHT_MAX_ROT_DEG:
        return None
    # Without a prior the solve bounds the principal point by nothing: 10 % of the image.
    return float(pp_prior_sigma_px) if pp_prior_sigma_px else 0.1 * max(camera.width, camera.height)


def halves_rotation(init_report: dict) -> float | None:
    """How far apart (deg) the initialization's halves of the drive put the rotation (None: not measured)."""
    st = init_report.get("structure") or {}
    v = st.get("rotation_spread_deg") if st.get("used") else None
    return float(v) if v is not None and math.isfinite(v) else None


def translation_to_search(init_report: dict, warnings: Sequence[str]) -> list[str]:
    """The translation components calibrate searches on the edges: those the initialization
    left unclaimed, unless the run's own warnings doubt its rotation or lens (the edges'
    translation would absorb their errors: simulated seed 56, SfM points off every surface,
    0.4 -> 2.3 m)."""
    return [] if concerns_from(warnings) else unclaimed_translation(init_report)


def assess_run(images: Sequence[np.ndarray], scans: Sequence[np.ndarray], calib: Calibration, *,
               frames: Sequence[int], used: Sequence[int], init_report: dict, warnings: Sequence[str],
               formal: dict[str, float] | None, pp_prior_sigma_px: float | None, seed: int = 0,
               probe_result: ProbeResult | None = None,
               probe_frames: Sequence[ProbeFrame] | None = None) -> Assessment:
    """:func:`assess` of a calibrate run's result on held-out ``frames`` (``used``: the
    refinement's), with what its initialization report and warnings say. A camera the user gave
    and the run held (the report's ``camera_held``) was not estimated here: its parameters are
    marked held (sigma 0), and the principal point's trade with the rotation does not apply."""
    camera_given = bool(init_report.get("camera_held"))
    return assess(images, scans, calib, frames=frames, formal=formal, independent=not set(frames) & set(used),
                  unclaimed_translation=unclaimed_translation(init_report), concerns=concerns_from(warnings),
                  held=params.INTRINSICS if camera_given else (), seed=seed,
                  pp_unsplit_px=None if camera_given else pp_unsplit(init_report, pp_prior_sigma_px, calib.camera),
                  halves_rotation_deg=halves_rotation(init_report), probe_result=probe_result,
                  probe_frames=probe_frames)


def assess_result(dataset, out_dir, *, camera: str | None = None, edge_translation: bool = True,
                  probe_cache=None) -> tuple[Calibration, Assessment]:
    """What calibrate's stages after the refinement make of a finished run in ``out_dir`` (its
    calibration.yaml and log.json): the unclaimed translation searched on the refinement
    frames' edges, kept where the held-out frames confirm it (as
    ``CalibrationPipeline.translation_from_edges``), then the assessment on
    the held-out frames. For runs made before calibrate had these stages: the refinement's
    result is the same, the scans are compensated by :func:`camlidar.init.motion.compensated`
    (calibrate uses its own deskew along the refined poses, within millimetres of it). A
    log.json without ``concerns`` (written before they were listed) is read as doubting nothing."""
    import json
    from pathlib import Path

    from camlidar.data.dataset import open_dataset
    from camlidar.init.motion import compensated
    from camlidar.trust.edge_probe import translation_from_edges

    out = Path(out_dir)
    log = json.loads((out / "log.json").read_text())
    calib = Calibration.load(out / "calibration.yaml")
    calib.extras = {}
    cfg = log.get("config", {})
    drive = open_dataset(dataset, camera=camera or cfg.get("camera", "image_02"))
    have_probe = probe_cache is not None and Path(probe_cache).is_file()
    used = log.get("frames", [])
    frames = held_out_frames(len(drive), used)
    init_report = log.get("initialization", {})
    doubting = set(log.get("concerns", []))
    warnings = [Concern(w) if w in doubting else w for w in log.get("warnings", [])]
    seed = cfg.get("refine", {}).get("seed", 0)
    cached, images, scans, held = None, [], [], None
    if have_probe:
        cached = ProbeResult(**json.loads(Path(probe_cache).read_text()))
        calib = Calibration.from_dict(json.loads(Path(probe_cache).with_suffix(".calib.json").read_text()))
    else:
        drive = compensated(drive, enabled=cfg.get("init", {}).get("motion_compensation", True))
        images = [drive[i].load_image() for i in frames]
        scans = [drive[i].load_points() for i in frames]
        held = prepare(images, scans, seed=seed)
        components = translation_to_search(init_report, warnings)
        if edge_translation and components:
            calib, _ = translation_from_edges(prepare([drive[i].load_image() for i in used],
                                                      [drive[i].load_points() for i in used], seed=seed),
                                              held, calib, components)
    result = assess_run(images, scans, calib, frames=frames, used=used, init_report=init_report, warnings=warnings,
                        formal=log.get("std"), pp_prior_sigma_px=cfg.get("refine", {}).get("pp_prior_sigma_px"),
                        seed=seed, probe_result=cached, probe_frames=held)
    if probe_cache is not None and cached is None:
        Path(probe_cache).write_text(json.dumps(result.probe.to_dict()))
        Path(probe_cache).with_suffix(".calib.json").write_text(json.dumps(calib.to_dict()))
    return calib, result
