"""One LiDAR, several cameras: a calibration per camera, the camera-to-camera transforms
through the LiDAR, and how well those agree with what the cameras see of each other.

Each camera is calibrated as ``calibrate`` does it alone (:class:`~camlidar.pipeline.
CalibrationPipeline`, its own initialization and refinement, no guess), except that the
LiDAR odometry, which depends on the scans only, runs once for all. The transform from camera
A to camera B follows: T_B_A = T_B_lidar inv(T_A_lidar).

The consistency figure is evidence neither calibration used: where two cameras see the same
scene at the same instant (a surround rig's overlapping views), their image features must lie
on each other's epipolar lines under the derived transform and the two lenses. Per pair and
frame: SIFT matches (ratio test, then a RANSAC fundamental matrix so that only correct matches
count), undistorted with each camera's own lens, and their Sampson distance in pixels under
the derived geometry: the median over all frames is the figure. Measured on the simulated
surround rig (3 frames): 0.13-0.15 px at the ground truth, 3.5 px with one camera's rotation
0.6 deg off, > 2 px for 1 deg of pitch; what moves points along the epipolar lines is seen
weakly or not at all (0.5 deg of yaw: 0.31 px; 5 cm along the baseline: none), so the figure
catches a wrong transform, it does not bound every component. Cameras that do not overlap have
no such figure (``None``, said why).

Outputs, staged and moved into place together: ``OUT/CAMERA/`` (every product of
``calibrate`` for that camera), ``OUT/rig.yaml`` (the transforms and the figures) and
``OUT/rig.html`` (a combined page: the per-camera verdicts, the transforms and the figures,
with links to each camera's report). The rig's status: ``consistent`` when every pair sharing
a view agrees within :data:`CONSISTENT_PX`, ``inconsistent`` otherwise (``calibrate`` then
exits 3, as for a failed camera), ``unchecked`` when no two cameras share a view.
"""

from __future__ import annotations

import html
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from camlidar.config import CalibrateConfig
from camlidar.data.bag import is_bag
from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.drive import Drive
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, matrix_to_rotvec
from camlidar.outputs import staged_output
from camlidar.pipeline import CalibrateOutcome, CalibrationPipeline
from camlidar.report.summary import estimate_text

RIG_PRODUCTS = ("rig.yaml", "rig.html")
# Above this median Sampson distance a pair's derived transform contradicts what the two cameras
# see: 0.13-0.15 px at the simulated rig's ground truth, 3.5 px with one camera 0.6 deg off.
CONSISTENT_PX = 2.0
MIN_MATCHES = 20  # a frame pair with fewer verified matches tells nothing about the geometry
CONSISTENCY_FRAMES = 6  # frame pairs the figure is measured on, spread over the drive


@dataclass
class RigOutcome:
    cameras: dict[str, CalibrateOutcome]
    relative: dict[str, dict[str, Any]]  # "A->B": T_B_A and its epipolar consistency
    out_dir: Path
    seconds: dict[str, float]

    @property
    def consistency(self) -> dict[str, Any]:
        """``consistent`` when every pair that shares a view agrees within CONSISTENT_PX,
        ``inconsistent`` (with the pairs) when one does not, ``unchecked`` when none shares a view."""
        figs = {k: r["epipolar"]["median_sampson_px"] for k, r in self.relative.items()}
        bad = sorted(k for k, v in figs.items() if v is not None and v > CONSISTENT_PX)
        if bad:
            return {"status": "inconsistent", "pairs": bad,
                    "reason": f"the cameras' own views contradict the transforms through the LiDAR by more than "
                              f"{CONSISTENT_PX:g} px: " + ", ".join(f"{k} {figs[k]:.1f} px" for k in bad)}
        if all(v is None for v in figs.values()):
            return {"status": "unchecked", "pairs": [], "reason": "no two cameras share a view"}
        return {"status": "consistent", "pairs": [], "reason": ""}

    def to_dict(self) -> dict:
        return {
            "cameras": {c: {"verdict": o.assessment.verdict.status, "calibration": f"{c}/calibration.yaml"}
                        for c, o in self.cameras.items()},
            "consistency": self.consistency,
            "camera_to_camera": self.relative,
            "seconds": self.seconds,
        }


def relative_transform(t_a_lidar: np.ndarray, t_b_lidar: np.ndarray) -> np.ndarray:
    """T_B_A: camera A's points in camera B (X_B = T_B_A X_A), through the LiDAR."""
    return np.asarray(t_b_lidar) @ invert(np.asarray(t_a_lidar))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], dtype=np.float64)


def fundamental(cam_a: Camera, cam_b: Camera, t_b_a: np.ndarray) -> np.ndarray:
    """F with x_B^T F x_A = 0 for undistorted pixels of A and B."""
    e = _skew(t_b_a[:3, 3]) @ t_b_a[:3, :3]
    return np.linalg.inv(cam_b.K).T @ e @ np.linalg.inv(cam_a.K)


def sampson_px(f: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Sampson distance (px) of pixel pairs (N,2) under F."""
    ha = np.c_[xa, np.ones(len(xa))]
    hb = np.c_[xb, np.ones(len(xb))]
    fa, ftb = ha @ f.T, hb @ f
    num = np.einsum("ij,ij->i", hb, fa)
    den = fa[:, 0] ** 2 + fa[:, 1] ** 2 + ftb[:, 0] ** 2 + ftb[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-12))


def _undistort(cam: Camera, pts: np.ndarray) -> np.ndarray:
    und = cv2.undistortPoints(pts.reshape(-1, 1, 2).astype(np.float64), cam.K, np.asarray(cam.D, dtype=np.float64),
                              P=cam.K)
    return und.reshape(-1, 2)


def epipolar_consistency(images_a: list[np.ndarray], images_b: list[np.ndarray], cam_a: Camera, cam_b: Camera,
                         t_b_a: np.ndarray) -> dict[str, Any]:
    """The median Sampson distance (px) of verified feature matches between simultaneous images
    of two cameras under the derived transform (see the module's text)."""
    sift = cv2.SIFT_create(nfeatures=4000)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    f = fundamental(cam_a, cam_b, t_b_a)
    dists, per_frame = [], []
    for ia, ib in zip(images_a, images_b):
        ka, da = sift.detectAndCompute(cv2.cvtColor(ia, cv2.COLOR_RGB2GRAY), None)
        kb, db = sift.detectAndCompute(cv2.cvtColor(ib, cv2.COLOR_RGB2GRAY), None)
        if da is None or db is None or len(ka) < MIN_MATCHES or len(kb) < MIN_MATCHES:
            per_frame.append(0)
            continue
        pairs = (p for p in matcher.knnMatch(da, db, k=2) if len(p) == 2)
        good = [m for m, n in pairs if m.distance < 0.75 * n.distance]
        if len(good) < MIN_MATCHES:
            per_frame.append(len(good))
            continue
        xa = _undistort(cam_a, np.float64([ka[m.queryIdx].pt for m in good]))
        xb = _undistort(cam_b, np.float64([kb[m.trainIdx].pt for m in good]))
        # Only matches a fundamental matrix of their own explains: wrong matches are not the calibration's error.
        _, mask = cv2.findFundamentalMat(xa, xb, cv2.FM_RANSAC, 1.0, 0.999)
        if mask is None or int(mask.sum()) < MIN_MATCHES:
            per_frame.append(0 if mask is None else int(mask.sum()))
            continue
        keep = mask.ravel().astype(bool)
        per_frame.append(int(keep.sum()))
        dists.append(sampson_px(f, xa[keep], xb[keep]))
    if not dists:
        return {"median_sampson_px": None, "matches": per_frame,
                "reason": f"no frame pair had {MIN_MATCHES} verified matches: the cameras do not share a view"}
    d = np.concatenate(dists)
    return {"median_sampson_px": float(np.median(d)), "p90_sampson_px": float(np.percentile(d, 90)),
            "matches": per_frame}


def calibrate_rig(dataset: str | Path, out: str | Path, config: CalibrateConfig, cameras: list[str], *,
                  inits: dict[str, Calibration] | None = None, ground_truths: dict[str, Calibration] | None = None,
                  force: bool = False, progress: bool = True, command: str = "") -> RigOutcome:
    """Calibrate every camera of ``cameras`` (``--camera`` names: image folders or topics)
    against the one LiDAR and derive the camera-to-camera transforms (see the module's text).
    ``ground_truths`` (optional) only fill each camera's error table in its log, as in calibrate."""
    if len(cameras) < 2 or len(set(cameras)) != len(cameras):
        raise CamlidarError("a rig calibration needs at least two different cameras")
    out = Path(out)
    bag = is_bag(dataset)
    names = {c: c.strip("/").replace("/", "_") or "camera" for c in cameras}
    products = [*names.values(), *RIG_PRODUCTS]
    t0 = time.perf_counter()
    seconds: dict[str, float] = {}
    outcomes: dict[str, CalibrateOutcome] = {}
    drives: dict[str, Drive] = {}
    with staged_output(out, force=force, products=products) as stage:
        odometry = None  # the first camera's (scan times, poses); the pipeline checks they are its scans'
        for cam in cameras:
            cfg = replace(config, image_topic=cam) if bag else replace(config, camera=cam)
            pipe = CalibrationPipeline(dataset, stage / names[cam], cfg, init=(inits or {}).get(cam),
                                       ground_truth=(ground_truths or {}).get(cam), force=True, progress=progress,
                                       command=command, odometry=odometry)
            t = time.perf_counter()
            outcomes[cam] = pipe.run()
            seconds[names[cam]] = time.perf_counter() - t
            drives[cam] = pipe.drive
            odometry = odometry or pipe.odometry
        t = time.perf_counter()
        relative = camera_to_camera(drives, cameras, outcomes)
        seconds["consistency"] = time.perf_counter() - t
        seconds["total"] = time.perf_counter() - t0
        result = RigOutcome(outcomes, relative, out, seconds)
        atomic_write_text(stage / "rig.yaml", yaml.safe_dump(result.to_dict(), sort_keys=False, width=120))
        atomic_write_text(stage / "rig.html", rig_html(result, names))
    return result


def camera_to_camera(drives: dict[str, Drive], cameras: list[str], outcomes: dict[str, CalibrateOutcome]
                     ) -> dict[str, dict[str, Any]]:
    """Per pair of cameras: T_B_A through the LiDAR and its epipolar consistency on up to
    CONSISTENCY_FRAMES simultaneous frames (the same frame index in both drives)."""
    n = min(len(d) for d in drives.values())
    picks = np.unique(np.linspace(0, n - 1, min(CONSISTENCY_FRAMES, n)).round().astype(int))
    images = {c: [drives[c][k].load_image() for k in picks] for c in cameras}
    out: dict[str, dict[str, Any]] = {}
    for i, a in enumerate(cameras):
        for b in cameras[i + 1:]:
            ca, cb = outcomes[a].calibration, outcomes[b].calibration
            t_b_a = relative_transform(ca.T_cam_lidar, cb.T_cam_lidar)
            out[f"{a} -> {b}"] = {
                "T_B_A": t_b_a.tolist(),
                "translation_m": t_b_a[:3, 3].tolist(),
                "rotation_deg": float(np.degrees(np.linalg.norm(matrix_to_rotvec(t_b_a[:3, :3])))),
                "epipolar": epipolar_consistency(images[a], images[b], ca.camera, cb.camera, t_b_a),
            }
    return out


def rig_html(result: RigOutcome, names: dict[str, str]) -> str:
    """The combined page: per camera its verdict and a link to its report; per pair the transform and figures."""
    rows = []
    for cam, o in result.cameras.items():
        v = o.assessment.verdict
        e = o.assessment.estimated_error
        est = html.escape(estimate_text(e)) if e else "not measured"  # no frame showed LiDAR contours
        rows.append(f"<tr><td><a href='{html.escape(names[cam])}/report.html'>{html.escape(cam)}</a></td>"
                    f"<td>{html.escape(v.status)}</td><td>{est}</td>"
                    f"<td>{html.escape('; '.join(v.reasons)[:300])}</td></tr>")
    pairs = []
    for key, r in result.relative.items():
        ep = r["epipolar"]
        fig = "-" if ep["median_sampson_px"] is None else f"{ep['median_sampson_px']:.2f} px"
        t = r["translation_m"]
        pairs.append(f"<tr><td>{html.escape(key)}</td><td>{t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f} m; "
                     f"{r['rotation_deg']:.2f}&deg;</td><td>{fig} ({sum(ep['matches'])} matches)</td></tr>")
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>camlidar rig</title>"
        "<style>body{font-family:sans-serif;margin:2em}td,th{border:1px solid #ccc;padding:4px 8px}"
        "table{border-collapse:collapse;margin-bottom:2em}</style></head><body>"
        "<h1>One LiDAR, several cameras</h1>"
        f"<p><b>Rig: {html.escape(result.consistency['status'])}</b> {html.escape(result.consistency['reason'])}</p>"
        "<h2>Per camera</h2><table><tr><th>camera</th><th>verdict</th><th>estimated error</th><th>reasons</th></tr>"
        + "".join(rows) + "</table>"
        "<h2>Camera to camera, through the LiDAR</h2><p>T_B_A = T_B_lidar inv(T_A_lidar). Consistency: the median "
        "Sampson distance of verified feature matches between simultaneous images under that transform and the "
        "two lenses (independent of both calibrations; 0.13-0.15 px at the ground truth of the simulated "
        "surround rig, 3.5 px with one camera 0.6&deg; off; blind to motion along the epipolar lines).</p>"
        "<table><tr><th>pair</th><th>transform</th><th>epipolar consistency</th></tr>" + "".join(pairs) + "</table>"
        f"<p>{result.seconds['total']:.0f} s in all.</p></body></html>"
    )
