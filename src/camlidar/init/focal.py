"""A starting focal length from the LiDAR's turns: the angle the rig turns is the same for both sensors.

Incremental SfM needs a starting focal length, and under forward motion it cannot correct a
poor one (COLMAP's default 1.2 x the image width is 55 % off for KITTI-like lenses). The
LiDAR odometry gives each frame pair's rotation angle in metres-free, calibration-free
terms; the camera's rotation between the same two images, from an essential matrix, depends
on the focal length assumed. The focal length whose rotations match the LiDAR's over a few
turning pairs is a good start (distortion ignored: it biases the estimate by a few per cent,
which SfM then removes).
"""

from __future__ import annotations

import cv2
import numpy as np

from camlidar.data.drive import Drive
from camlidar.geometry.transforms import invert, rotation_angle


def _gray(drive: Drive, k: int, scale: float) -> np.ndarray:
    img = cv2.cvtColor(drive[k].load_image(), cv2.COLOR_RGB2GRAY)
    if scale < 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return img


def turning_pairs(lidar_poses: np.ndarray, min_deg: float = 5.0, max_deg: float = 30.0, max_gap: int = 15,
                  max_pairs: int = 8) -> list[tuple[int, int, float]]:
    """Frame pairs (i, j, LiDAR rotation angle in degrees) that turned enough, spread over the drive."""
    n = len(lidar_poses)
    cands = []
    for i in range(n):
        for j in range(i + 1, min(n, i + max_gap + 1)):
            ang = float(np.rad2deg(rotation_angle((invert(lidar_poses[i]) @ lidar_poses[j])[:3, :3])))
            if min_deg <= ang <= max_deg:
                cands.append((i, j, ang))
                break  # the shortest pair from i that turned enough: most overlap
    if len(cands) <= max_pairs:
        return cands
    pick = np.linspace(0, len(cands) - 1, max_pairs).round().astype(int)
    return [cands[p] for p in pick]


def focal_from_turns(
    drive: Drive,
    lidar_poses: np.ndarray,
    factors: np.ndarray | None = None,
    max_size: int = 1000,
    min_pairs: int = 3,
) -> tuple[float | None, dict]:
    """The focal length (pixels, full resolution) whose camera rotations best match the LiDAR's.

    None when fewer than ``min_pairs`` frame pairs turned enough or matched; ``info`` holds the
    pairs and the median angle mismatch at the estimate.
    """
    w, h = drive.image_size()
    scale = min(1.0, max_size / max(w, h))
    factors = np.geomspace(0.3, 2.0, 48) if factors is None else np.asarray(factors)
    pairs = turning_pairs(lidar_poses)
    info: dict = {"pairs": [(i, j, round(a, 2)) for i, j, a in pairs]}
    if len(pairs) < min_pairs:
        info["reason"] = f"only {len(pairs)} frame pairs turned by 5-30 deg"
        return None, info
    matches = []
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    cx, cy = (w * scale - 1) / 2, (h * scale - 1) / 2
    sift = cv2.SIFT_create(nfeatures=3000)
    for i, j, ang_l in pairs:
        k1, d1 = sift.detectAndCompute(_gray(drive, i, scale), None)
        k2, d2 = sift.detectAndCompute(_gray(drive, j, scale), None)
        if d1 is None or d2 is None or len(k1) < 50 or len(k2) < 50:
            continue
        good = [m for m, n in matcher.knnMatch(d1, d2, k=2) if m.distance < 0.75 * n.distance]
        if len(good) < 50:
            continue
        matches.append((np.float64([k1[m.queryIdx].pt for m in good]), np.float64([k2[m.trainIdx].pt for m in good]),
                        ang_l))
    if len(matches) < min_pairs:
        info["reason"] = f"only {len(matches)} turning pairs had enough feature matches"
        return None, info

    def mismatch(fac: float) -> float:
        f = fac * max(w, h) * scale
        K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])  # noqa: N806
        errs = []
        for p1, p2, ang_l in matches:
            try:
                E, mask = cv2.findEssentialMat(p1, p2, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)  # noqa: N806
                if E is None or E.shape != (3, 3):
                    errs.append(np.inf)
                    continue
                _, R, _, _ = cv2.recoverPose(E, p1, p2, K, mask=mask)  # noqa: N806
            except cv2.error:  # a degenerate RANSAC sample (the 5-point solver's polynomial)
                errs.append(np.inf)
                continue
            errs.append(abs(np.rad2deg(rotation_angle(R)) - ang_l))
        return float(np.median(errs))

    cv2.setRNGSeed(0)  # RANSAC: the same answer on every run
    coarse = [mismatch(f) for f in factors]
    best = float(factors[int(np.argmin(coarse))])
    fine_f = best * np.linspace(0.95, 1.05, 11)  # the coarse grid steps by 4 %
    fine = [mismatch(f) for f in fine_f]
    best = float(fine_f[int(np.argmin(fine))])
    info.update({"used_pairs": len(matches), "median_mismatch_deg": float(min(fine)), "factor": best})
    return best * max(w, h), info
