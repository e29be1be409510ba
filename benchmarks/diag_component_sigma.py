"""Each component's error against its reported 1 sigma, on bench_real.py's runs (issue #21).

bench_trust.py measures coverage per group (the norm of the translation, rotation and lens
errors against the norm of their sigmas); this table is per component, from the runs that
bench_real.py left in its work folder (``DIR/runs/NAME/calibration.yaml`` and ``log.json``),
with the edge probe's offset, spread and unit (the change that moves the contours by one pixel
on average) that the sigma is made of (``trust.assess.uncertainty``); the distortion's sigma, in
runs made before session 31's change (none since), is the final solve's alone. The ground truth
(``bench_real.prepare``) is read here only. Seconds per drive; nothing is recomputed:

    .venv/bin/python benchmarks/diag_component_sigma.py --work DIR [--only k0009 s44 ...]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from bench_real import NAMES, prepare

from camlidar.data.calibration import Calibration
from camlidar.geometry.transforms import matrix_to_rotvec
from camlidar.params import DISTORTION, PP_ROTATION
from camlidar.trust.assess import RESOLUTION_PX

EXTRINSIC = ("rx", "ry", "rz", "tx", "ty", "tz")
LENS = ("fx", "fy", "cx", "cy")


GROUPS = {"translation": ("tx", "ty", "tz"), "rotation": ("rx", "ry", "rz"), "lens": LENS}
GROUPS_UNITS = (("translation", "[cm]"), ("rotation", "[deg]"), ("lens", "[px]"))
SCALE = (100.0, math.degrees(1.0), 1.0)


def _norms(keys, errs, sigma, new_sigma) -> tuple[float, float | None, float | None]:
    """The group's error norm, and its sigma's norm as given and with the resolution (None: one not determined)."""
    e = math.sqrt(sum(errs[k] ** 2 for k in keys))
    if any(not sigma.get(k) for k in keys):
        return e, None, None
    return (e, math.sqrt(sum(sigma[k] ** 2 for k in keys)),
            math.sqrt(sum(new_sigma.get(k, sigma[k]) ** 2 for k in keys)))


def errors(est: Calibration, gt: Calibration) -> dict[str, float]:
    """Per component, in the units of ``uncertainty_1sigma`` (rotation: left perturbation, rad)."""
    dr = matrix_to_rotvec(est.T_cam_lidar[:3, :3] @ gt.T_cam_lidar[:3, :3].T)
    dt = est.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3]
    out = dict(zip(EXTRINSIC, [*dr, *dt]))
    out.update({k: getattr(est.camera, k) - getattr(gt.camera, k) for k in LENS})
    out.update(zip(DISTORTION, (e - g for e, g in zip(est.camera.distortion, gt.camera.distortion))))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", required=True)
    ap.add_argument("--only", nargs="+", default=list(NAMES))
    ap.add_argument("--with-resolution", action="store_true",
                    help="the runs' sigmas have the probe's resolution already (made at 28's change or later)")
    a = ap.parse_args()
    with_resolution = a.with_resolution
    work = Path(a.work)
    print("| drive | verdict | " + " | ".join(EXTRINSIC + LENS + DISTORTION) + " |")
    print("|---|---|" + "---|" * len(EXTRINSIC + LENS + DISTORTION))
    beyond, beyond_floor, claimed = [], [], 0
    norms: list[tuple] = []
    for name in a.only:
        run = work / "runs" / name
        if not (run / "log.json").is_file():
            continue
        _, gt, _ = prepare(name, work, 30)
        est = Calibration.load(run / "calibration.yaml")
        assessment = json.loads((run / "log.json").read_text())["assessment"]
        sigma = assessment["uncertainty_1sigma"]
        units = assessment["probe"]["units"]
        cells = []
        errs = errors(est, gt)
        new_sigma: dict[str, float] = {}
        for k, e in errs.items():
            s = sigma.get(k)
            if not s:
                cells.append("n.d.")
                continue
            claimed += 1
            z = abs(e) / s
            if z > 3:
                beyond.append(f"{name} {k} ({z:.1f})")
            cells.append(f"{z:.1f}" + (" **>3**" if z > 3 else ""))
            if not with_resolution and k not in DISTORTION:  # the probe does not resolve the distortion
                # The sigma as trust.assess now makes it from the run's (made before the probe's
                # resolution joined it): that term added in quadrature, where the principal
                # point's through the rotation it is traded against.
                rot = PP_ROTATION.get(k)
                extra = (units[k] if k in units else getattr(est.camera, k) * units["f"] if k in ("fx", "fy")
                         else getattr(est.camera, "fx" if k == "cx" else "fy") * units[rot])
                new_sigma[k] = math.hypot(s, RESOLUTION_PX * extra)
                if abs(e) / new_sigma[k] > 3:
                    beyond_floor.append(f"{name} {k}")
        print(f"| {name} | {assessment['verdict']['status']} | " + " | ".join(cells) + " |")
        norms.append((name, *(_norms(keys, errs, sigma, new_sigma) for keys in GROUPS.values())))
    print(f"\n|error| / sigma per component; n.d.: not determined (no sigma). {len(beyond)} of {claimed} "
          f"components with a sigma beyond 3 sigma: " + (", ".join(beyond) or "none") + ".")
    print("\nPer group as bench_trust.py counts it (norms over the components; a group with one not determined "
          "makes no claim): error, then sigma" + ("" if with_resolution else " as the run gave it -> with the resolution")
          + "\n\n| drive | " + " | ".join(f"{g} {u}" for g, u in GROUPS_UNITS) + " |\n|---|---|---|---|")
    for name, *groups in norms:
        print(f"| {name} | " + " | ".join(f"{e * m:.2f}: " + ("n.d." if so is None else f"{so * m:.2f}" + (
            "" if with_resolution else f" -> {sn * m:.2f}")) for (e, so, sn), m in zip(groups, SCALE)) + " |")
    if not with_resolution:
        print(f"With the edge probe's resolution ({RESOLUTION_PX:g} contour px along each direction) in the "
              f"sigma: {len(beyond_floor)} (" + (", ".join(beyond_floor) or "none") + ").")


if __name__ == "__main__":
    main()
