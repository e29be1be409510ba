"""The surface adjustment's principal-point prior at other widths (a diagnosis for issue #21;
run by hand, not part of the suite).

The paper anchors a weak prior on the principal point at SfM's (``surface_priors.PP_PRIOR_PX``:
1 sigma 50 px here; the refinement's is 20 px). On a straight drive the principal point and the
rotation trade along a valley (results_valley.md): does a narrower prior hold it where SfM put
it, and is that better? For each drive, ``initialize`` runs as in ``calibrate`` with no guess
and the arguments of its structure stage (``initialize._structure_stage``: the registration of
the SfM model to the scans, then the surface adjustments) are kept; the stage is then run again
with each width, everything else unchanged. The ground truth (``bench_real.prepare``) is read
here only, to score. Each drive takes its ``initialize`` (2-5 min) and 25-45 s per width:

    .venv/bin/python benchmarks/diag_pp_prior.py --work DIR --widths 50 20 10 [--only k0009 s41 s43]

``DIR`` is ``bench_real.py``'s work folder (the re-imaged and simulated drives are made there
if missing).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from bench_real import prepare
from diag_valley import capture

import camlidar.init.initialize as ini
import camlidar.init.surface_priors as sp
from camlidar.geometry.transforms import matrix_to_rotvec


def structure_stage_inputs(drive_dir) -> tuple[tuple, dict]:
    """The (args, kwargs) of ``initialize._structure_stage`` on the drive, to run it again. The
    dense tracks' features started ahead are left out: they are closed with the initialization
    (a straight drive uses none; the stage then extracts its own)."""
    args, kwargs = capture(drive_dir, "_structure_stage")
    return args[:7], {k: v for k, v in kwargs.items() if k != "dense"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", required=True)
    ap.add_argument("--widths", nargs="+", type=float, default=[50.0, 20.0, 10.0])
    ap.add_argument("--only", nargs="+", default=["k0009", "s41", "s43"])
    a = ap.parse_args()
    print("| drive | prior 1σ [px] | translation [cm] (x, y, z) | rotation [°] | fx, cx, cy error [px] | solve [s] |")
    print("|---|---|---|---|---|---|")
    keep = sp.PP_PRIOR_PX
    for name in a.only:
        root, gt, _ = prepare(name, Path(a.work), 30)
        args, kwargs = structure_stage_inputs(root)
        g = gt.camera
        for px in a.widths:
            sp.PP_PRIOR_PX = px
            t0 = time.perf_counter()
            try:
                T, cam, _, _ = ini._structure_stage(*args, **kwargs)  # noqa: N806
            finally:
                sp.PP_PRIOR_PX = keep
            d = 100 * (T[:3, 3] - gt.T_cam_lidar[:3, 3])
            r = np.rad2deg(np.linalg.norm(matrix_to_rotvec(T[:3, :3] @ gt.T_cam_lidar[:3, :3].T)))
            print(f"| {name} | {px:g} | {np.linalg.norm(d):.2f} ({d[0]:+.1f}, {d[1]:+.1f}, {d[2]:+.1f}) | {r:.3f} | "
                  f"{cam.fx - g.fx:+.1f}, {cam.cx - g.cx:+.1f}, {cam.cy - g.cy:+.1f} | "
                  f"{time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
