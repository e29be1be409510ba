"""Where the surface adjustment settles along the principal-point / rotation valley, and why
(a diagnosis for issue #21; run by hand, not part of the suite).

For each drive, ``initialize`` runs as in ``calibrate`` with no guess, and the arguments of its
last surface adjustment (:func:`camlidar.init.surface_ba.lidar_bundle_adjust`) are kept. That
adjustment is then solved again, everything else unchanged, with

- other seeds (the 3000-point subset of the SfM tracks): is the place along the valley noise?
- p1, p2 held at zero, or at the ground truth (prior 1e-4): how much of it is the tangential
  distortion, which takes up part of a yaw (p2) or a pitch (p1) that a shift of the principal
  point leaves (``surface_priors.TANGENTIAL_PRIOR``)?
- the principal point held at the ground truth (its prior 0.01 px): what the rest does then;
- no test for sliding tracks (``surface_ba.SLIDE_CHI2``), or a looser one;
- or (``--tangential-scan``) the tangential prior's 1 sigma alone, from calibrate's to tight;
- or (``--aspect-scan``) the square-pixel prior's 1 sigma alone (``surface_priors.ASPECT_PRIOR``),
  calibrate's and wider: the simulated drives' and the re-imaged KITTI lens has fy / fx - 1 =
  -0.003, the rectified KITTI images 0.

The ground truth (``bench_real.prepare``) is read here only, to score each solve and for the
two oracle rows. Rows go to stdout as Markdown; each drive takes its ``initialize`` (2-5 min)
and about 10-40 s per solve on 2 cores:

    .venv/bin/python benchmarks/diag_valley.py --work DIR [--only k0009 k0009-lens s41 ...]

``DIR`` is ``bench_real.py``'s work folder (the re-imaged and simulated drives are made there
if missing).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from bench_real import NAMES, prepare

import camlidar.init.initialize as ini
import camlidar.init.surface_ba as sb
import camlidar.init.surface_priors as sp
from camlidar.data.dataset import open_dataset
from camlidar.geometry.transforms import matrix_to_rotvec
from camlidar.metrics import reprojection_error_px, rotation_error_deg


def capture(drive_dir, target: str = "lidar_bundle_adjust") -> tuple[tuple, dict]:
    """``initialize`` on the drive; the (args, kwargs) of its last call of ``initialize.<target>``
    (default: its last surface adjustment)."""
    kept: dict = {}
    real = getattr(ini, target)

    def keep(*args, **kwargs):
        kept["call"] = (args, dict(kwargs))
        return real(*args, **kwargs)

    setattr(ini, target, keep)
    try:
        ini.initialize(open_dataset(drive_dir), progress=False)
    finally:
        setattr(ini, target, real)
    return kept["call"]


class _TangentialAt(sp.SurfacePriors):
    """The priors with p1, p2 held about ``centre`` instead of zero."""

    centre = np.zeros(2)

    def residuals(self, cam, R):  # noqa: N803
        r, j = super().residuals(cam, R)
        if self.tangential_std:
            r = r.copy()
            r[6:8] -= self.centre / self.tangential_std
        return r, j


def solve(args: tuple, kwargs: dict, *, seed: int = 0, tangential: float | None = None,
          tangential_centre=None, pp=None, slide: float | None | str = "default", aspect: float | None = None):
    """One adjustment of the captured inputs with the variant's settings (module state restored)."""
    saved = (sb.SurfacePriors, sb.SLIDE_CHI2, sp.PP_PRIOR_PX, sp.ASPECT_PRIOR)
    kw = {**kwargs, "seed": seed}
    a = list(args)
    try:
        if tangential is not None:
            kw["tangential_prior"] = tangential
        if tangential_centre is not None:
            _TangentialAt.centre = np.asarray(tangential_centre, float)
            sb.SurfacePriors = _TangentialAt
        if pp is not None:
            a[3] = replace(a[3], cx=pp[0], cy=pp[1])
            sp.PP_PRIOR_PX = 0.01
        if slide != "default":
            sb.SLIDE_CHI2 = slide
        if aspect is not None:
            sp.ASPECT_PRIOR = aspect
        return sb.lidar_bundle_adjust(*a, **kw)
    finally:
        sb.SurfacePriors, sb.SLIDE_CHI2, sp.PP_PRIOR_PX, sp.ASPECT_PRIOR = saved


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", required=True, help="bench_real.py's work folder")
    ap.add_argument("--only", nargs="*", default=["k0009", "k0009-lens", "s41", "s42", "s43", "s44"], choices=NAMES)
    ap.add_argument("--frames", type=int, default=30, help="frames of a simulated drive made here")
    ap.add_argument("--tangential-scan", action="store_true",
                    help="instead of the variants above: the tangential prior's 1 sigma at 0.002 (as in calibrate), "
                         "1e-3, 5e-4 and 2e-4")
    ap.add_argument("--aspect-scan", action="store_true",
                    help="instead: the square-pixel prior's 1 sigma at 0.002 (as in calibrate), 0.005, 0.01 and 0.03")
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    for name in args.only:
        drive_dir, gt, what = prepare(name, work, args.frames)
        t0 = time.perf_counter()
        cargs, ckw = capture(drive_dir)
        print(f"\n### {name}: {what} (initialize {time.perf_counter() - t0:.0f} s)\n")
        print("| variant | cost | fx, fy error [px] | cx, cy error [px] | p1, p2 (truth) | rotation error x, y, z [deg] "
              "| rotation [deg] | translation [cm] | lens [px] | halves' cx error [px] |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        g = gt.camera
        true_p = np.asarray(g.distortion[2:4], float)
        variants = [("as in calibrate (seed 0)", {}), *[(f"seed {s}", {"seed": s}) for s in (1, 2, 3)],
                    ("p1, p2 held at 0", {"tangential": 1e-4}),
                    ("p1, p2 held at the truth", {"tangential": 1e-4, "tangential_centre": true_p}),
                    ("principal point held at the truth", {"pp": (g.cx, g.cy)}),
                    ("no sliding-track test", {"slide": None}),
                    ("sliding-track test chi2 36 (16)", {"slide": 36.0})]
        if args.tangential_scan:
            variants = [(f"p1, p2 prior 1 sigma {t:g}" + (" (as in calibrate)" if t == sp.TANGENTIAL_PRIOR else ""),
                         {"tangential": t}) for t in (sp.TANGENTIAL_PRIOR, 1e-3, 5e-4, 2e-4)]
        if args.aspect_scan:
            variants = [(f"fy / fx prior 1 sigma {a:g}" + (" (as in calibrate)" if a == sp.ASPECT_PRIOR else ""),
                         {"aspect": a}) for a in (sp.ASPECT_PRIOR, 0.005, 0.01, 0.03)]
        for label, opts in variants:
            r = solve(cargs, ckw, **opts)
            c = r.camera
            e = np.degrees(matrix_to_rotvec(r.T_cam_lidar[:3, :3] @ gt.T_cam_lidar[:3, :3].T))
            hp = np.asarray(r.diagnostics["halves_principal_point"])[:, 0] - g.cx
            lens = reprojection_error_px(g, c)
            print(f"| {label} | {r.diagnostics['cost']:.1f} | {c.fx - g.fx:+.1f}, {c.fy - g.fy:+.1f} | "
                  f"{c.cx - g.cx:+.1f}, {c.cy - g.cy:+.1f} | "
                  f"{c.distortion[2]:+.5f}, {c.distortion[3]:+.5f} ({true_p[0]:+.5f}, {true_p[1]:+.5f}) | "
                  f"{e[0]:+.3f}, {e[1]:+.3f}, {e[2]:+.3f} | {rotation_error_deg(gt.T_cam_lidar, r.T_cam_lidar):.3f} | "
                  f"{100 * np.linalg.norm(r.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3]):.2f} | {lens:.2f} | "
                  f"{hp[0]:+.1f}, {hp[1]:+.1f} |", flush=True)


if __name__ == "__main__":
    main()
