"""Pinhole camera with radial-tangential ("plumb_bob", OpenCV) distortion.

Conventions: pixel centres at integer coordinates (OpenCV), distortion order
[k1, k2, p1, p2, k3], parameter vector [fx, fy, cx, cy, k1, k2, p1, p2, k3].
All functions are vectorised over N points and work in float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

PARAM_NAMES: tuple[str, ...] = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def max_valid_radius(k1: float, k2: float, k3: float) -> float:
    """Largest undistorted normalised radius up to which r -> r_d(r) is monotonic.

    r_d(r) = r (1 + k1 r^2 + k2 r^4 + k3 r^6); dr_d/dr = 1 + 3k1 s + 5k2 s^2 + 7k3 s^3
    with s = r^2 (Leotta et al., WACV 2022). Returns sqrt of the smallest positive real
    root in s, or ``inf`` when the derivative never vanishes for s > 0.
    """
    coeffs = [7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]  # highest degree first, for np.roots
    while coeffs and coeffs[0] == 0.0:
        coeffs.pop(0)
    if len(coeffs) <= 1:
        return math.inf
    roots = np.roots(coeffs)
    best = math.inf
    for root in roots:
        # np.roots returns slightly complex values for double real roots; a root whose
        # imaginary part is negligible relative to its size is treated as real.
        if abs(root.imag) <= 1e-9 * max(1.0, abs(root.real)) and root.real > 0.0:
            s = float(root.real)
            # Polish the root with a few Newton steps on the cubic (np.roots is ~1e-12).
            for _ in range(3):
                g = 1 + 3 * k1 * s + 5 * k2 * s * s + 7 * k3 * s**3
                dg = 3 * k1 + 10 * k2 * s + 21 * k3 * s * s
                if dg == 0.0:
                    break
                s -= g / dg
            if s > 0.0:
                best = min(best, s)
    return math.sqrt(best) if math.isfinite(best) else math.inf


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with radial-tangential distortion and an image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    width: int = 0
    height: int = 0
    _r_max: float = field(default=math.nan, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = tuple(float(v) for v in self.distortion)
        if len(d) != 5:
            raise ValueError(f"distortion needs 5 values [k1, k2, p1, p2, k3], got {len(d)}")
        object.__setattr__(self, "distortion", d)
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "_r_max", max_valid_radius(d[0], d[1], d[4]))

    # ------------------------------------------------------------------ parameters
    @property
    def params(self) -> np.ndarray:
        """[fx, fy, cx, cy, k1, k2, p1, p2, k3] as a float64 array."""
        return np.array([self.fx, self.fy, self.cx, self.cy, *self.distortion], dtype=np.float64)

    @classmethod
    def from_params(cls, params: np.ndarray, width: int, height: int) -> Camera:
        p = [float(v) for v in np.asarray(params, dtype=np.float64).ravel()]
        if len(p) != 9:
            raise ValueError(f"expected 9 intrinsic parameters, got {len(p)}")
        return cls(p[0], p[1], p[2], p[3], tuple(p[4:9]), width=width, height=height)

    def with_params(self, params: np.ndarray) -> Camera:
        return Camera.from_params(params, self.width, self.height)

    def with_distortion(self, distortion: tuple[float, ...]) -> Camera:
        return replace(self, distortion=tuple(distortion))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the matrix
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:  # noqa: N802
        return np.array(self.distortion, dtype=np.float64)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    @property
    def r_max(self) -> float:
        """Maximum valid undistorted normalised radius (``inf`` when the lens never folds)."""
        return self._r_max

    # ------------------------------------------------------------------ distortion
    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised undistorted (N,2) -> normalised distorted (N,2)."""
        k1, k2, p1, p2, k3 = self.distortion
        x = xy[:, 0]
        y = xy[:, 1]
        r2 = x * x + y * y
        f = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * f + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y)
        return np.stack([xd, yd], axis=1)

    def _distort_jacobian(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """d(xd, yd)/d(x, y), shape (N,2,2)."""
        k1, k2, p1, p2, k3 = self.distortion
        r2 = x * x + y * y
        f = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        df = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # df/d(r2)
        j = np.empty((x.shape[0], 2, 2))
        j[:, 0, 0] = f + 2.0 * x * x * df + 2.0 * p1 * y + 6.0 * p2 * x
        j[:, 0, 1] = 2.0 * x * y * df + 2.0 * p1 * x + 2.0 * p2 * y
        j[:, 1, 0] = 2.0 * x * y * df + 2.0 * p1 * x + 2.0 * p2 * y
        j[:, 1, 1] = f + 2.0 * y * y * df + 6.0 * p1 * y + 2.0 * p2 * x
        return j

    # ------------------------------------------------------------------ projection
    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Pixels inside the image; pixel centres are integers, so the border is at -0.5."""
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] <= self.width - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] <= self.height - 0.5 - margin)
        )

    def project(self, points_cam: np.ndarray, in_image: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points (N,3) to pixels (N,2).

        ``valid`` is Z > 0 and the normalised radius below :attr:`r_max` (beyond it the
        lens folds points back into the image); with ``in_image`` also inside the image.
        Invalid points still get a (meaningless but finite where possible) pixel.
        """
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        front = z > 0.0
        zs = np.where(front, z, 1.0)
        xy = p[:, :2] / zs[:, None]
        r2 = np.einsum("ij,ij->i", xy, xy)
        valid = front & (r2 < self._r_max**2)
        d = self.distort(xy)
        uv = np.empty_like(d)
        uv[:, 0] = self.fx * d[:, 0] + self.cx
        uv[:, 1] = self.fy * d[:, 1] + self.cy
        if in_image:
            valid &= self.in_image(uv)
        return uv, valid

    def project_with_jacobians(
        self, points_cam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N,2), valid (N,), d uv/d X (N,2,3) and d uv/d intrinsics (N,2,9)."""
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        uv, valid = self.project(p)
        z = np.where(p[:, 2] > 0, p[:, 2], 1.0)
        x = p[:, 0] / z
        y = p[:, 1] / z
        k1, k2, p1, p2, k3 = self.distortion
        n = p.shape[0]
        jd = self._distort_jacobian(x, y)
        # d(x, y)/d(X, Y, Z)
        jn = np.zeros((n, 2, 3))
        jn[:, 0, 0] = 1.0 / z
        jn[:, 0, 2] = -x / z
        jn[:, 1, 1] = 1.0 / z
        jn[:, 1, 2] = -y / z
        fscale = np.array([self.fx, self.fy])
        j_point = fscale[None, :, None] * np.einsum("nij,njk->nik", jd, jn)

        r2 = x * x + y * y
        r4 = r2 * r2
        f = 1.0 + k1 * r2 + k2 * r4 + k3 * r4 * r2
        xd = x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * f + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y)
        j_intr = np.zeros((n, 2, 9))
        j_intr[:, 0, 0] = xd
        j_intr[:, 1, 1] = yd
        j_intr[:, 0, 2] = 1.0
        j_intr[:, 1, 3] = 1.0
        j_intr[:, 0, 4] = self.fx * x * r2
        j_intr[:, 1, 4] = self.fy * y * r2
        j_intr[:, 0, 5] = self.fx * x * r4
        j_intr[:, 1, 5] = self.fy * y * r4
        j_intr[:, 0, 6] = self.fx * 2.0 * x * y
        j_intr[:, 1, 6] = self.fy * (r2 + 2.0 * y * y)
        j_intr[:, 0, 7] = self.fx * (r2 + 2.0 * x * x)
        j_intr[:, 1, 7] = self.fy * 2.0 * x * y
        j_intr[:, 0, 8] = self.fx * x * r4 * r2
        j_intr[:, 1, 8] = self.fy * y * r4 * r2
        return uv, valid, j_point, j_intr

    # ------------------------------------------------------------------ unprojection
    def _radial_inverse(self, rd: np.ndarray, r_lim: float, iterations: int = 40) -> np.ndarray:
        """r in [0, r_lim] with r (1 + k1 r^2 + k2 r^4 + k3 r^6) = rd (tangential terms ignored).

        Bracketed Newton (bisection whenever a step leaves the bracket); radii the lens cannot
        reach end at the bracket's top and are flagged by the caller's residual check.
        """
        k1, k2, _, _, k3 = self.distortion
        if k1 == 0.0 and k2 == 0.0 and k3 == 0.0:
            return rd.copy()

        def radial(r: np.ndarray) -> np.ndarray:
            s = r * r
            return r * (1.0 + s * (k1 + s * (k2 + s * k3)))

        if math.isfinite(r_lim):
            hi = np.full_like(rd, r_lim)
        else:
            # No fold: r_d is increasing without bound, so doubling finds a bracket.
            hi = np.maximum(rd, 1e-12)
            for _ in range(60):
                short = radial(hi) < rd
                if not short.any():
                    break
                hi[short] *= 2.0
        lo = np.zeros_like(rd)
        r = np.minimum(rd, hi)
        idx = np.arange(rd.size)
        for _ in range(iterations):
            ri, rdi = r[idx], rd[idx]
            s = ri * ri
            g = ri * (1.0 + s * (k1 + s * (k2 + s * k3))) - rdi
            # Done at rounding level (the 2-D Newton polishes afterwards).
            moving = np.abs(g) > 4e-16 * rdi
            idx, ri, g, s = idx[moving], ri[moving], g[moving], s[moving]
            if idx.size == 0:
                break
            dg = 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3))
            loi = np.where(g < 0.0, ri, lo[idx])
            hii = np.where(g > 0.0, ri, hi[idx])
            with np.errstate(divide="ignore", invalid="ignore"):
                step = ri - g / dg
            inside = (step > loi) & (step < hii) & (dg > 0.0)
            r[idx] = np.where(inside, step, 0.5 * (loi + hii))
            lo[idx], hi[idx] = loi, hii
        return r

    def undistort_normalized(
        self, xyd: np.ndarray, iterations: int = 30, tol: float = 1e-14
    ) -> tuple[np.ndarray, np.ndarray]:
        """Invert the distortion by Newton's method: (N,2) distorted -> (N,2), converged (N,).

        Iterates are kept inside r_max, where the map is invertible; a point is flagged
        when Newton does not reach ``tol`` (normalised units) or ends beyond r_max.
        """
        xyd = np.asarray(xyd, dtype=np.float64).reshape(-1, 2)
        # Clamp just inside the fold: a looser clamp (e.g. 0.999 r_max) made every point in the
        # last 0.1 % of the valid radius fail, although Newton converges there.
        r_lim = (1.0 - 1e-9) * self._r_max if math.isfinite(self._r_max) else math.inf
        # Start from the exact radial inverse: starting at xyd, a pincushion lens (xyd beyond
        # r_max) pinned Newton at the clamp, where the derivative vanishes, and never converged.
        rd = np.hypot(xyd[:, 0], xyd[:, 1])
        r0 = self._radial_inverse(rd, r_lim)
        scale = np.divide(r0, rd, out=np.ones_like(rd), where=rd > 0)
        xy = xyd * scale[:, None]
        active = np.ones(xy.shape[0], dtype=bool)
        if math.isfinite(r_lim):
            # No preimage inside r_max: the distorted radius exceeds the largest the lens makes,
            # even allowing for the tangential shift (at most 3*sqrt(2)*(|p1|+|p2|)*r^2). Skipping
            # these keeps Newton from spending all its iterations on them.
            k1, k2, p1, p2, k3 = self.distortion
            s_lim = r_lim * r_lim
            rd_lim = r_lim * (1.0 + s_lim * (k1 + s_lim * (k2 + s_lim * k3)))
            active &= rd <= rd_lim + 4.25 * (abs(p1) + abs(p2)) * s_lim
        err = np.full(xy.shape[0], np.inf)
        for _ in range(iterations):
            idx = np.nonzero(active)[0]
            if idx.size == 0:
                break
            cur = xy[idx]
            res = self.distort(cur) - xyd[idx]
            e = np.abs(res).max(axis=1)
            err[idx] = e
            done = e < tol
            active[idx[done]] = False
            idx = idx[~done]
            if idx.size == 0:
                break
            cur = cur[~done]
            res = res[~done]
            j = self._distort_jacobian(cur[:, 0], cur[:, 1])
            det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
            det = np.where(np.abs(det) < 1e-300, 1e-300, det)
            dx = (j[:, 1, 1] * res[:, 0] - j[:, 0, 1] * res[:, 1]) / det
            dy = (-j[:, 1, 0] * res[:, 0] + j[:, 0, 0] * res[:, 1]) / det
            new = cur - np.stack([dx, dy], axis=1)
            if math.isfinite(r_lim):
                r = np.hypot(new[:, 0], new[:, 1])
                over = r > r_lim
                new[over] *= (r_lim / r[over])[:, None]
            xy[idx] = new
        # Final residual check for those still active after the loop.
        res = np.abs(self.distort(xy) - xyd).max(axis=1)
        r = np.hypot(xy[:, 0], xy[:, 1])
        # With tangential terms the 2-D map folds slightly before r_max in some directions; a
        # solution where the Jacobian is not orientation-preserving lies beyond that fold.
        j = self._distort_jacobian(xy[:, 0], xy[:, 1])
        det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
        converged = (res < max(tol, 1e-13)) & (r < self._r_max) & np.isfinite(res) & (det > 0.0)
        return xy, converged

    def unproject(self, uv: np.ndarray, return_valid: bool = False):
        """Pixels (N,2) -> rays (N,3) with z = 1.

        With ``return_valid`` also returns a bool (N,) flagging where the inverse of the
        distortion converged inside r_max. (Kept as a flag so ``rays = cam.unproject(uv)``
        stays a plain array.)
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        xyd = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=1)
        xy, ok = self.undistort_normalized(xyd)
        rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        return (rays, ok) if return_valid else rays

    # ------------------------------------------------------------------ plausibility
    def corner_pixels(self) -> np.ndarray:
        w, h = self.width, self.height
        return np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])

    def plausibility(self) -> list[str]:
        """Problems with this lens for its image, in words (empty list: plausible).

        A lens is implausible when its radial map folds (stops being monotonic) before the
        farthest image corner, or when the inverse distortion fails at a corner.
        """
        problems: list[str] = []
        if not (self.fx > 0 and self.fy > 0):
            problems.append(f"focal lengths must be positive (fx={self.fx:g}, fy={self.fy:g})")
            return problems
        if self.width <= 0 or self.height <= 0:
            problems.append("image size unknown")
            return problems
        corners = self.corner_pixels()
        xyd = np.stack([(corners[:, 0] - self.cx) / self.fx, (corners[:, 1] - self.cy) / self.fy], 1)
        rd_corner = float(np.hypot(xyd[:, 0], xyd[:, 1]).max())
        if math.isfinite(self._r_max):
            k1, k2, _, _, k3 = self.distortion
            s = self._r_max**2
            rd_max = self._r_max * (1 + k1 * s + k2 * s * s + k3 * s**3)
            if rd_max <= rd_corner:
                problems.append(
                    f"the lens folds inside the image: distortion is monotonic only up to a "
                    f"distorted radius of {rd_max:.3f}, the farthest corner is at {rd_corner:.3f}"
                )
                return problems
        _, ok = self.undistort_normalized(xyd)
        if not ok.all():
            problems.append("the distortion cannot be inverted at an image corner")
        return problems

    def is_plausible(self) -> bool:
        return not self.plausibility()

    def scaled(self, factor: float) -> Camera:
        """The same lens for an image resized by ``factor`` (pixel centres stay integers)."""
        s = float(factor)
        return Camera(
            self.fx * s,
            self.fy * s,
            (self.cx + 0.5) * s - 0.5,
            (self.cy + 0.5) * s - 0.5,
            self.distortion,
            width=int(round(self.width * s)),
            height=int(round(self.height * s)),
        )

    def pixel_grid(self, step: float = 1.0) -> np.ndarray:
        """Pixel centres of the image on a regular grid, (N,2)."""
        u = np.arange(0.0, self.width, step)
        v = np.arange(0.0, self.height, step)
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu.ravel(), vv.ravel()], axis=1)
