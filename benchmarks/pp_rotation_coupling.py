"""How much of an extrinsic rotation the intrinsics can absorb, per camera preset (run by hand).

    .venv/bin/python benchmarks/pp_rotation_coupling.py [--deg 0.7] [--sigma-px 0.5] [--observations 40000]

A camera rotated by a small angle about its x or y axis moves every pixel almost like a shift
of the principal point; what is left after the best re-fit of the intrinsics (fx fy cx cy k1 k2
p1 p2 k3) is the only signature, in the images, of a yaw or pitch against a principal-point
error. Everything the camera sees goes through its lens (SfM tracks, the direction of travel
in the hand-eye alignment, LiDAR points projected for the network), so this residual bounds
how well the principal point can be told from the rotation by any method. The Cramér–Rao bound
below assumes an exact lens model and unbiased, independent pixel noise: with the OPENCV model
of COLMAP (no k3) the lens error alone is printed beside it for comparison.
"""

from __future__ import annotations

import argparse

import numpy as np

from camlidar.geometry.lens import grid_rays, refit_lens, rotation_pp_coupling
from camlidar.geometry.transforms import rotvec_to_matrix
from camlidar.sim.drive import CAMERA_PRESETS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--deg", type=float, default=0.7, help="rotation tried (degrees)")
    ap.add_argument("--sigma-px", type=float, default=0.5, help="pixel noise of one observation")
    ap.add_argument("--observations", type=int, default=40000, help="observations spread over the image")
    args = ap.parse_args()
    print(f"| camera | axis | pp shift that absorbs {args.deg}° [px] | left after re-fit, RMS [px] | "
          f"Cramér–Rao σ of the angle, {args.observations} obs. at {args.sigma_px} px [°] | σ as pp [px] |")
    print("|---|---|---|---|---|---|")
    couplings = {}
    for name, cam in CAMERA_PRESETS.items():
        coupling = couplings[name] = rotation_pp_coupling(cam, angle_deg=args.deg, grid=40)
        for label, c in coupling.items():
            shift = c["pp_shift_px_per_deg"] * args.deg
            rms = c["residual_rms_px_per_deg"] * args.deg
            # The signature grows linearly with the angle: information (rms/deg)^2 / sigma^2 per observation.
            sigma_deg = args.sigma_px / (c["residual_rms_px_per_deg"] * np.sqrt(args.observations))
            f = cam.fx if label == "yaw" else cam.fy
            print(f"| {name} {cam.width}×{cam.height} | {label} | {shift:+.2f} | {rms:.3f} | {sigma_deg:.4f} | "
                  f"{np.deg2rad(sigma_deg) * f:.2f} |")
    print()
    # Held distortion: which part of the lens hides a yaw. The radial terms are centred at the
    # principal point, so where they are strong, moving cx moves them and they take up the yaw's
    # x^2 term by themselves (k1 near -1/3 is near an equidistant lens, where a yaw is a shift).
    subsets = (("fx fy cx cy", [0, 1, 2, 3]), ("+ p1 p2", [0, 1, 2, 3, 6, 7]))
    print(f"A {args.deg}° yaw with part of the lens re-fitted (the rest held at the truth), RMS left [px] "
          "(cx shift [px]):")
    print()
    print("| camera | " + " | ".join(label for label, _ in subsets) + " | all nine |")
    print("|---|" + "---|" * (len(subsets) + 1))
    for name, cam in CAMERA_PRESETS.items():
        uv, rays = grid_rays(cam, 40)
        turned = rays @ rotvec_to_matrix(np.array([0.0, np.radians(args.deg), 0.0])).T
        cells = []
        for _, free in subsets:
            p, r = refit_lens(cam, turned, uv, free)
            cells.append(f"{np.sqrt(np.mean(np.sum(r**2, axis=1))):.3f} ({p[2] - cam.cx:+.1f})")
        yaw = couplings[name]["yaw"]  # all nine re-fitted: the first table's yaw row
        cells.append(f"{yaw['residual_rms_px_per_deg'] * args.deg:.3f} ({yaw['pp_shift_px_per_deg'] * args.deg:+.1f})")
        print(f"| {name} {cam.width}×{cam.height} (k1 {cam.distortion[0]:+.3f}) | " + " | ".join(cells) + " |")
    print()
    print("Lens-model error of COLMAP's OPENCV model (k3 = 0) on each preset, re-fit of the other eight:")
    for name, cam in CAMERA_PRESETS.items():
        uv, rays = grid_rays(cam, 40)
        _, r = refit_lens(cam.with_params(np.r_[cam.params[:8], 0.0]), rays, uv, free=list(range(8)))
        rms = float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
        print(f"- {name}: RMS {rms:.3f} px, max {np.abs(r).max():.3f} px (true k3 {cam.distortion[4]:+.4f})")


if __name__ == "__main__":
    main()
