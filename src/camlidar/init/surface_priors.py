"""The surface adjustment's priors: principal point, square pixels, and the motion alignment's rotation.

The rotation prior is the motion alignment's rotation with its uncertainty. That rotation is
of SfM's camera frame, which an error of SfM's principal point turns (:func:`pp_frame_rotation`):
the prior can follow the principal point as the adjustment moves it (``couple_pp``), or be
widened for a principal point nobody measured (:func:`widen_rotation_prior`). See
:func:`camlidar.init.surface_ba.lidar_bundle_adjust` for the measurements behind both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import matrix_to_rotvec

# The intrinsics the adjustment frees (indices into Camera.params; its Jacobians, the priors'
# included, have their columns in this order): fx fy cx cy k1 k2 p1 p2 k3. SfM's OPENCV model
# has no k3 (COLMAP's FULL_OPENCV does not start from scratch); on a wide lens that model is
# 4.5 px RMS off (benchmarks/pp_rotation_coupling.py), which the principal point and the
# rotation absorbed (wide simulated drives: cx 6-8 px and 0.44 deg off with k3 held at zero,
# 0.4-1.1 px and 0.05-0.09 deg with it free).
FREE_INTRINSICS = (0, 1, 2, 3, 4, 5, 6, 7, 8)
# A camera the user gave as known (``calibrate --init`` with a camera alone): nothing is freed.
HELD_INTRINSICS: tuple[int, ...] = ()
PP_PRIOR_PX = 50.0
# fy / fx - 1 about square pixels: the short vertical field of view pins fy weakly, and this
# holds it near fx (wider, 0.005 to 0.03, it helped one of six drives and hurt the others:
# benchmarks/results_valley.md, session 34).
ASPECT_PRIOR = 0.002
ROT_PRIOR_FLOOR_DEG = 0.1
# Without turns the hand-eye's rotation about the direction of travel (nearly the optical axis)
# rests on the road normals (SfM's ground points, 5 % of its points on a simulated drive) and
# on steering corrections of a degree or two; its formal 1-sigma there, 0.07-0.12 deg, is no
# error bar: on six straight drives it was 0.2-2.4 deg off (KITTI 0009 1.7, re-imaged 0.2;
# simulated: roof rig 0.7, van rig 2.4, KITTI rig 1.1 and 0.2). The surfaces determine that roll
# (it turns the image about its centre, which no intrinsic mimics). Surface adjustments of
# those six drives on their captured inputs, prior floor 0.1 -> 1 deg: rotation 0.81 -> 0.34,
# 1.16 -> 1.29, 1.08 -> 0.45, 1.56 -> 0.29, 0.41 -> 0.24, 0.38 -> 0.38 deg (mean 0.90 ->
# 0.50; 0.5 and 2 deg within 0.11 deg of 1 on each: benchmarks/results_real.md, session 17).
STRAIGHT_ROT_PRIOR_FLOOR_DEG = 1.0
# A principal point nobody measured: its guess's 1-sigma error as a share of the larger image
# side (KITTI camera 02: 11 / 15 px from the centre of 1242x375; the simulated KITTI lens: cy 31 px).
PP_GUESS_STD_FRAC = 0.05
# Real lenses' decentering distortion p1, p2: a few 1e-4 to 1.4e-3 (KITTI's cameras). A pitch
# and a shift of cy move distant points alike but for a keystone (1.1 px mean over the KITTI
# image at 1.5 deg), and p1 takes up a third of it (p2 likewise for the yaw and cx): on straight
# drives the adjustment's cy then wandered with p1 -0.005 (simulated roof rig: cy 26 px, 1.66
# deg off; held to 2e-3: 13 px, 1.08 deg). Tighter priors bias lenses that have KITTI's p1
# (1e-3: 2.2 px more cy error on a simulated turning drive; 2e-3: none).
TANGENTIAL_PRIOR: float | None = 0.002


def pp_frame_rotation(d_pp: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Rotation vector (camera axes) of the camera frame that a principal point ``d_pp`` px off gives.

    A camera whose principal point is taken (cx + dx, cy + dy) reads every pixel as a ray turned
    by about -dx / fx about its y axis and +dy / fy about its x axis: SfM run with it recovers
    that turned frame, and so does any alignment of its motion with the LiDAR's.
    """
    return np.array([d_pp[1] / fy, -d_pp[0] / fx, 0.0])


@dataclass
class SurfacePriors:
    """The priors of one adjustment, whitened: residuals and Jacobian at a camera and rotation."""

    pp0: np.ndarray  # principal point start
    R0: np.ndarray  # rotation of the motion alignment
    rot_whiten: np.ndarray  # (3,3): rows = principal axes (camera frame) / their sigma (radians)
    couple_pp: bool = True  # the prior's rotation follows the principal point (see lidar_bundle_adjust)
    tangential_std: float | None = None  # 1-sigma of p1, p2 about zero (None: no prior)
    free: tuple[int, ...] = FREE_INTRINSICS  # the intrinsics adjusted (the globals' first columns)

    def residuals(self, cam: Camera, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
        """Whitened prior residuals (8,) and their Jacobian (8, n_globals) in the global parameters
        (the free intrinsics, rotation, translation) at the camera ``cam`` and rotation ``R``."""
        rot = matrix_to_rotvec(R @ self.R0.T)
        if self.couple_pp:
            rot = rot + pp_frame_rotation(self.pp0 - np.array([cam.cx, cam.cy]), cam.fx, cam.fy)
        tan = (np.asarray(cam.distortion[2:4], float) / self.tangential_std if self.tangential_std
               else np.zeros(2))
        r = np.concatenate([(np.array([cam.cx, cam.cy]) - self.pp0) / PP_PRIOR_PX,
                            self.rot_whiten @ rot,
                            [(cam.fy - cam.fx) / (cam.fx * ASPECT_PRIOR)], tan])
        free = list(self.free)
        g = len(free)
        j = np.zeros((8, g + 6))
        if self.tangential_std:
            for row, name in ((6, 6), (7, 7)):
                if name in free:
                    j[row, free.index(name)] = 1.0 / self.tangential_std
        # Columns of the intrinsics that are free (the priors on fixed ones are constant).
        for row, name in ((0, 2), (1, 3)):
            if name in free:
                j[row, free.index(name)] = 1.0 / PP_PRIOR_PX
        if self.couple_pp:
            # pp_frame_rotation is linear in its offset, which is pp0 - (cx, cy).
            for name, unit in ((2, (1.0, 0.0)), (3, (0.0, 1.0))):
                if name in free:
                    j[2:5, free.index(name)] = -self.rot_whiten @ pp_frame_rotation(np.array(unit), cam.fx, cam.fy)
        j[2:5, g:g + 3] = self.rot_whiten  # small-angle: log(exp(d) R R0^T) ~ log(R R0^T) + d
        if 0 in free and 1 in free:
            j[5, free.index(0)] = -cam.fy / (cam.fx**2 * ASPECT_PRIOR)
            j[5, free.index(1)] = 1.0 / (cam.fx * ASPECT_PRIOR)
        return r, j


def widen_rotation_prior(
    prior: tuple[np.ndarray, np.ndarray, np.ndarray], camera: Camera, pp_std_px: float,
    floor_deg: float = ROT_PRIOR_FLOOR_DEG,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The motion alignment's rotation prior, made as uncertain as a principal point ``pp_std_px`` unknown.

    The camera's motion comes from SfM, through its camera: with the principal point held at
    a guess, that camera frame is turned about its x axis by the error of cy over fy and about
    its y axis by that of cx over fx, however well the motions agree (simulated KITTI-lens
    s-curve, SfM kept the image centre: cy 25 px and the rotation 1.47 deg off, held there by
    a 0.05-0.1 deg prior; widened by 3.7 deg, 3 px and 0.16 deg: benchmarks/results_init.md,
    session 7).
    """
    r, std, axes = (np.asarray(v, float) for v in prior)
    cov = axes.T @ np.diag(np.maximum(std, np.deg2rad(floor_deg)) ** 2) @ axes
    cov += np.diag([np.arctan(pp_std_px / camera.fy) ** 2, np.arctan(pp_std_px / camera.fx) ** 2, 0.0])
    w, v = np.linalg.eigh(cov)
    return r, np.sqrt(w), v.T
