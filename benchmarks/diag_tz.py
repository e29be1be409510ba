"""The surface adjustment's translation along the optical axis (a diagnosis for issue #21; run by
hand, not part of the suite).

On every row of results_real.md the translation's error along camera z (forward, along the
road) is positive: +1.3 to +4.5 cm. Does the adjustment stop short of its minimum (more
iterations, the last gate again), or does its cost prefer that place? For each drive,
``initialize`` runs as in ``calibrate`` with no guess, the arguments of its surface adjustment
are kept (``diag_valley.capture``: the last call of ``initialize.lidar_bundle_adjust``), and it is solved
again: as run; with 100 instead of 30 iterations per gate and two more 0.1 m gates; started at
the ground truth (camera and extrinsic; the SfM points placed through it); started from its own
result, the points placed again through that. The ground truth (``bench_real.prepare``) is read
here only. Each drive takes its ``initialize`` (1.5-4 min) and 5-10 s per row:

    .venv/bin/python benchmarks/diag_tz.py --work DIR [--only s43 s41 k0009]

``DIR`` is ``bench_real.py``'s work folder (the re-imaged and simulated drives are made there
if missing). The costs compare like with like only roughly: each solve associates its own
points with the surfaces (the on-surface count is printed beside it).
"""

from __future__ import annotations

import functools

import numpy as np
from bench_real import diag_drives
from diag_valley import capture

import camlidar.init.surface_ba as sba
from camlidar.geometry.transforms import matrix_to_rotvec


def _solve(a, kw, iterations: int = 30, gates=sba.GATES_M):
    real_lm, real_run = sba._lm, sba._run
    sba._lm = functools.partial(real_lm, iterations=iterations)
    sba._run = lambda prob, maps, st, ref_row, _gates, pri: real_run(prob, maps, st, ref_row, gates, pri)
    try:
        return sba.lidar_bundle_adjust(*a, **kw)
    finally:
        sba._lm, sba._run = real_lm, real_run


def main() -> None:
    columns = ["drive", "adjustment", "translation error x, y, z [cm]", "rotation [°]", "fx, cx, cy error [px]",
               "cost (on surface)"]
    for name, root, gt in diag_drives(__doc__, ["s43", "s41", "k0009"], columns):
        args, kw = capture(root)  # initialize's last surface adjustment
        sfm, maps, poses, camera, T, scale = args  # noqa: N806
        first = _solve(args, kw)
        rows = [("as run", first),
                ("100 iterations, 0.1 m gate 3x", _solve(args, kw, 100, (*sba.GATES_M, 0.1, 0.1))),
                ("started at the truth", _solve((sfm, maps, poses, gt.camera, gt.T_cam_lidar, scale), kw)),
                ("started at its result", _solve((sfm, maps, poses, first.camera, first.T_cam_lidar, scale), kw))]
        g = gt.camera
        for tag, r in rows:
            dt = (r.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3]) * 100
            dr = np.rad2deg(np.linalg.norm(matrix_to_rotvec(r.T_cam_lidar[:3, :3] @ gt.T_cam_lidar[:3, :3].T)))
            c = r.camera
            print(f"| {name} | {tag} | {dt[0]:+.2f}, {dt[1]:+.2f}, {dt[2]:+.2f} | {dr:.3f} | "
                  f"{c.fx - g.fx:+.1f}, {c.cx - g.cx:+.1f}, {c.cy - g.cy:+.1f} | "
                  f"{r.diagnostics['cost']:.1f} ({r.n_on_surface}) |", flush=True)


if __name__ == "__main__":
    main()
