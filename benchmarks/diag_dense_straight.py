"""The dense tracks on straight drives (a diagnosis for issue #21; run by hand, not part of the suite).

The surface adjustment takes dense tracks (features on every frame, cameras at the odometry's
poses: ``init.tracks``) only where the drive turns. On a straight drive the yaw and cx trade
along a valley that only the x-squared term of the perspective splits (results_valley.md);
more tracks spread over the image might see more of it. For each drive, ``initialize`` runs as
in ``calibrate`` with no guess and the arguments of its structure stage are kept; the stage
then runs again as it is and with the dense tracks on. The ground truth
(``bench_real.prepare``) is read here only, to score. 2-5 min per drive and 1-3 min per run:

    .venv/bin/python benchmarks/diag_dense_straight.py --work DIR [--only k0009 s41 s43]
"""

from __future__ import annotations

import inspect
import textwrap
import time

import numpy as np
from bench_real import diag_drives
from diag_pp_prior import structure_stage_inputs

import camlidar.init.initialize as ini
from camlidar.geometry.transforms import matrix_to_rotvec

AS_IS = "if config.dense_tracks and not straight:"


def dense_everywhere():
    """``_structure_stage`` with the dense tracks on straight drives too (its source, one line changed)."""
    src = textwrap.dedent(inspect.getsource(ini._structure_stage))
    assert AS_IS in src, "initialize._structure_stage changed: update this script"
    namespace = dict(vars(ini))
    exec(src.replace(AS_IS, "if config.dense_tracks:"), namespace)  # noqa: S102 - a diagnosis, our own source
    return namespace["_structure_stage"]


def main() -> None:
    columns = ["drive", "dense tracks", "translation [cm] (x, y, z)", "rotation [°] (x, y, z)",
               "fx, cx, cy error [px]", "tracks", "s"]
    for name, root, gt in diag_drives(__doc__, ["k0009", "s41", "s43"], columns):
        args, kwargs = structure_stage_inputs(root)
        g = gt.camera
        for label, stage in (("as now (off)", ini._structure_stage), ("on", dense_everywhere())):
            t0 = time.perf_counter()
            T, cam, rep, _ = stage(*args, **kwargs)  # noqa: N806
            d = 100 * (T[:3, 3] - gt.T_cam_lidar[:3, 3])
            r = np.rad2deg(matrix_to_rotvec(T[:3, :3] @ gt.T_cam_lidar[:3, :3].T))
            n = rep.get("dense_tracks", {}).get("points", "-")
            print(f"| {name} | {label} | {np.linalg.norm(d):.2f} ({d[0]:+.1f}, {d[1]:+.1f}, {d[2]:+.1f}) | "
                  f"{np.linalg.norm(r):.3f} ({r[0]:+.3f}, {r[1]:+.3f}, {r[2]:+.3f}) | "
                  f"{cam.fx - g.fx:+.1f}, {cam.cx - g.cx:+.1f}, {cam.cy - g.cy:+.1f} | {n} | "
                  f"{time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
