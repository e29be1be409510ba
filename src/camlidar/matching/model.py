"""A small RAFT-family network for LiDAR-to-image flow, sized for a 2-core CPU.

Structure (after RAFT / CMRNext, slimmed): separate convolutional encoders for the RGB
image and the Fourier-encoded sparse LiDAR depth, both to 1/8 resolution; an all-pairs
correlation volume between LiDAR and RGB features, average-pooled into a pyramid; a
ConvGRU that repeatedly looks the volume up around the current flow estimate (radius r on
every level) and updates the flow. Heads give the flow and a per-pixel Laplace scale b
(the expected end-point error, in pixels); the confidence reported to users is 1/(1+b).

The flow is predicted on the LiDAR image's grid at 1/8 resolution and read back at each
kept LiDAR pixel by bilinear sampling, so the loss is computed exactly at the points that
have ground truth. At 1/8 resolution and the crop sizes used here the all-pairs volume is
small (2048^2 per sample for 256x512), cheaper on a CPU than an on-the-fly local one.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
import torch.nn.functional as F  # noqa: N812 - the usual alias
from torch import nn


@dataclass
class ModelConfig:
    """Sizes of the network (stored in every checkpoint)."""

    fourier_levels: int = 6
    widths: tuple[int, int, int] = (16, 32, 48)  # encoder channels at 1/2, 1/4, 1/8
    feature_dim: int = 48
    hidden_dim: int = 48
    context_dim: int = 32
    motion_dim: int = 48
    corr_levels: int = 4
    corr_radius: int = 3
    iters: int = 6  # at inference; training may use fewer (RAFT generalises to more)
    res_quarter: bool = False  # a residual block at 1/4 resolution (costly on a CPU)
    # Fixed edge channels computed inside the network: the image's gradient magnitude beside the
    # RGB, and the scan's occluding contours (both sides of a depth jump) beside the Fourier depth.
    # They give the correlation volume a cross-modal signal from the first step, which the learnt
    # features alone did not find in CPU-sized trainings (docs/training/README.md).
    edge_channels: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in known}
        if "widths" in kw:
            kw["widths"] = tuple(int(v) for v in kw["widths"])
        return cls(**kw)

    @property
    def lidar_channels(self) -> int:
        return 2 * self.fourier_levels + 1

    @property
    def rgb_in(self) -> int:
        return 3 + (1 if self.edge_channels else 0)

    @property
    def lidar_in(self) -> int:
        return self.lidar_channels + (2 if self.edge_channels else 0)


CONTOUR_RATIO = 1.3  # a neighbour this much farther (nearer) makes a point a foreground (background) contour
CONTOUR_WINDOW = 9  # pixels; LiDAR rows lie a few pixels apart in the image


def image_edges(rgb: torch.Tensor) -> torch.Tensor:
    """(B,3,H,W) normalised RGB -> (B,1,H,W) gradient magnitude scaled by its image mean, in [0,1)."""
    gray = rgb.mean(1, keepdim=True)
    k = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], dtype=rgb.dtype, device=rgb.device) / 8
    gx = F.conv2d(gray, k.view(1, 1, 3, 3), padding=1)
    gy = F.conv2d(gray, k.t().contiguous().view(1, 1, 3, 3), padding=1)
    mag = torch.sqrt(gx * gx + gy * gy + 1e-12)
    mag = mag / (mag.mean(dim=(2, 3), keepdim=True) + 1e-6)
    return torch.tanh(mag / 3.0)


def lidar_contours(depth: torch.Tensor) -> torch.Tensor:
    """(B,1,H,W) sparse depth (0: empty) -> (B,2,H,W): foreground and background contour points."""
    occupied = depth > 0
    r = CONTOUR_WINDOW // 2
    far = F.max_pool2d(depth, CONTOUR_WINDOW, stride=1, padding=r)
    big = torch.where(occupied, depth, torch.full_like(depth, 1e6))
    near = -F.max_pool2d(-big, CONTOUR_WINDOW, stride=1, padding=r)
    fg = occupied & (far > depth * CONTOUR_RATIO)
    bg = occupied & (near * CONTOUR_RATIO < depth)
    return torch.cat([fg, bg], 1).to(depth.dtype)


class ResBlock(nn.Module):
    def __init__(self, c: int, norm: bool):
        super().__init__()
        self.c1 = nn.Conv2d(c, c, 3, padding=1)
        self.c2 = nn.Conv2d(c, c, 3, padding=1)
        self.n1 = nn.InstanceNorm2d(c) if norm else nn.Identity()
        self.n2 = nn.InstanceNorm2d(c) if norm else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.n1(self.c1(x)))
        y = self.n2(self.c2(y))
        return F.relu(x + y)


class Encoder(nn.Module):
    """Three stride-2 stages to 1/8 resolution, one residual block at 1/4 and 1/8."""

    def __init__(
        self, in_ch: int, widths: tuple[int, int, int], out_dim: int, first_kernel: int, norm: bool, res_quarter: bool
    ):
        super().__init__()
        w0, w1, w2 = widths

        def nrm(c: int) -> nn.Module:
            return nn.InstanceNorm2d(c) if norm else nn.Identity()

        self.stem = nn.Sequential(
            nn.Conv2d(in_ch, w0, first_kernel, stride=2, padding=first_kernel // 2), nrm(w0), nn.ReLU(inplace=True),
            nn.Conv2d(w0, w1, 3, stride=2, padding=1), nrm(w1), nn.ReLU(inplace=True),
            ResBlock(w1, norm) if res_quarter else nn.Identity(),
            nn.Conv2d(w1, w2, 3, stride=2, padding=1), nrm(w2), nn.ReLU(inplace=True),
            ResBlock(w2, norm),
        )
        self.out = nn.Conv2d(w2, out_dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.stem(x))


class CorrPyramid:
    """All-pairs correlation between LiDAR (query) and RGB features, pooled over the RGB side (RAFT)."""

    def __init__(self, f_query: torch.Tensor, f_target: torch.Tensor, levels: int, radius: int):
        b, c, h, w = f_query.shape
        q = f_query.flatten(2).transpose(1, 2) / math.sqrt(c)  # (B, HW, C)
        # Average-pooling the volume over the target side equals correlating with average-pooled
        # target features (the correlation is linear in them): one small matmul per level instead
        # of pooling an HW x HW volume, which dominated the CPU time at full resolution.
        self.pyramid = []
        target = f_target
        for lvl in range(levels):
            if lvl > 0:
                target = F.avg_pool2d(target, 2, stride=2, ceil_mode=True)
            hl, wl = target.shape[-2:]
            corr = torch.matmul(q, target.flatten(2))  # (B, HW, hl*wl)
            self.pyramid.append(corr.reshape(b * h * w, 1, hl, wl))
        self.radius = radius
        self.shape = (b, h, w)
        r = torch.arange(-radius, radius + 1, dtype=f_query.dtype, device=f_query.device)
        dy, dx = torch.meshgrid(r, r, indexing="ij")
        self.delta = torch.stack([dx, dy], dim=-1).reshape(1, 2 * radius + 1, 2 * radius + 1, 2)

    def lookup(self, coords: torch.Tensor) -> torch.Tensor:
        """coords (B,2,H,W) in 1/8-grid cells of the RGB map -> (B, levels*(2r+1)^2, H, W)."""
        b, h, w = self.shape
        xy = coords.permute(0, 2, 3, 1).reshape(b * h * w, 1, 1, 2)
        out = []
        for lvl, corr in enumerate(self.pyramid):
            hl, wl = corr.shape[-2:]
            pts = xy / (2**lvl) + self.delta
            # align_corners=True: cell i has normalised coordinate 2 i / (n-1) - 1.
            gx = 2.0 * pts[..., 0] / max(wl - 1, 1) - 1.0
            gy = 2.0 * pts[..., 1] / max(hl - 1, 1) - 1.0
            s = F.grid_sample(corr, torch.stack([gx, gy], -1), align_corners=True, padding_mode="zeros")
            out.append(s.reshape(b, h, w, -1))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous()


class ConvGRU(nn.Module):
    def __init__(self, hidden: int, inp: int):
        super().__init__()
        self.zr = nn.Conv2d(hidden + inp, 2 * hidden, 3, padding=1)
        self.q = nn.Conv2d(hidden + inp, hidden, 3, padding=1)

    def forward(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        hx = torch.cat([h, x], dim=1)
        z, r = torch.sigmoid(self.zr(hx)).chunk(2, dim=1)
        q = torch.tanh(self.q(torch.cat([r * h, x], dim=1)))
        return (1 - z) * h + z * q


class UpdateBlock(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        corr_ch = cfg.corr_levels * (2 * cfg.corr_radius + 1) ** 2
        md = cfg.motion_dim
        self.corr_enc = nn.Conv2d(corr_ch, 64, 1)
        self.flow_enc = nn.Sequential(nn.Conv2d(2, 16, 5, padding=2), nn.ReLU(inplace=True))
        self.motion = nn.Conv2d(64 + 16, md - 2, 3, padding=1)
        self.gru = ConvGRU(cfg.hidden_dim, md + cfg.context_dim)
        self.flow_head = nn.Sequential(
            nn.Conv2d(cfg.hidden_dim, 48, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(48, 2, 3, padding=1)
        )

    def forward(self, h, ctx, corr, flow):
        c = F.relu(self.corr_enc(corr))
        f = self.flow_enc(flow)
        m = torch.cat([F.relu(self.motion(torch.cat([c, f], 1))), flow], 1)
        h = self.gru(h, torch.cat([m, ctx], 1))
        return h, self.flow_head(h)


class FlowNet(nn.Module):
    """LiDAR-image -> RGB-image flow; see the module docstring."""

    stride = 8

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg or ModelConfig()
        c = self.cfg
        self.rgb_enc = Encoder(c.rgb_in, c.widths, c.feature_dim, first_kernel=5, norm=True, res_quarter=c.res_quarter)
        self.lidar_enc = Encoder(
            c.lidar_in, c.widths, c.feature_dim, first_kernel=3, norm=True, res_quarter=c.res_quarter
        )
        # Context (GRU initial state + per-iteration input) from the LiDAR image, as in CMRNext.
        self.ctx_enc = nn.Sequential(
            nn.Conv2d(c.widths[2], c.widths[2], 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c.widths[2], c.hidden_dim + c.context_dim, 1),
        )
        self.update = UpdateBlock(c)
        self.conf_head = nn.Sequential(
            nn.Conv2d(c.hidden_dim + 2, 32, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(32, 1, 3, padding=1)
        )

    def forward(self, rgb: torch.Tensor, lidar: torch.Tensor, iters: int | None = None):
        """rgb (B,3,H,W), lidar (B,C,H,W), H and W multiples of 8.

        Returns a list of flows (B,2,H/8,W/8) in *full-resolution pixels*, one per
        iteration, and the log Laplace scale (B,1,H/8,W/8) of the last one.
        """
        iters = iters or self.cfg.iters
        if self.cfg.edge_channels:
            rgb = torch.cat([rgb, image_edges(rgb)], 1)
            # The last Fourier channel is the normalised depth itself (encoding.fourier_depth).
            lidar = torch.cat([lidar, lidar_contours(lidar[:, -1:])], 1)
        f_rgb = self.rgb_enc(rgb)
        trunk = self.lidar_enc.stem(lidar)
        f_lid = self.lidar_enc.out(trunk)
        hc = self.ctx_enc(trunk)
        h = torch.tanh(hc[:, : self.cfg.hidden_dim])
        ctx = F.relu(hc[:, self.cfg.hidden_dim :])
        corr = CorrPyramid(f_lid, f_rgb, self.cfg.corr_levels, self.cfg.corr_radius)
        # The finest all-pairs volume, for the training's matching loss (see matching.train).
        self.corr0 = corr.pyramid[0] if self.training else None
        b, _, hh, ww = f_lid.shape
        ys, xs = torch.meshgrid(
            torch.arange(hh, dtype=rgb.dtype, device=rgb.device),
            torch.arange(ww, dtype=rgb.dtype, device=rgb.device),
            indexing="ij",
        )
        coords0 = torch.stack([xs, ys], 0)[None].expand(b, -1, -1, -1)
        flow = torch.zeros(b, 2, hh, ww, dtype=rgb.dtype, device=rgb.device)  # in 1/8 cells
        flows = []
        for _ in range(iters):
            flow = flow.detach()
            feats = corr.lookup(coords0 + flow)
            h, delta = self.update(h, ctx, feats, flow)
            flow = flow + delta
            flows.append(flow * self.stride)
        log_b = self.conf_head(torch.cat([h, flow.detach()], 1))
        return flows, log_b


def sample_at(field: torch.Tensor, uv: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """Bilinear read of a (B,C,h,w) map at full-resolution pixels uv (B,M,2) -> (B,M,C).

    The map covers the padded image (width x height) so that feature cell i spans pixels
    [8i - 0.5, 8i + 7.5): with align_corners=False a pixel u maps to (u + 0.5) / width.
    """
    gx = (uv[..., 0] + 0.5) / width * 2.0 - 1.0
    gy = (uv[..., 1] + 0.5) / height * 2.0 - 1.0
    grid = torch.stack([gx, gy], -1)[:, :, None, :]  # (B,M,1,2)
    out = F.grid_sample(field, grid, align_corners=False, padding_mode="border")  # (B,C,M,1)
    return out[..., 0].permute(0, 2, 1)


def load_widening(model: nn.Module, state_dict: dict) -> list[str]:
    """Load ``state_dict`` into ``model``, zero-filling input channels the model has and it lacks.

    Lets a network with the edge channels start from one trained without them: the new
    channels' first-layer weights start at zero, so it begins as the old network. Returns the
    names of the widened tensors.
    """
    own = model.state_dict()
    merged = dict(state_dict)
    widened = []
    for name, value in state_dict.items():
        tgt = own.get(name)
        if tgt is None or tgt.shape == value.shape:
            continue
        if tgt.dim() == value.dim() == 4 and tgt.shape[0] == value.shape[0] and tgt.shape[2:] == value.shape[2:]:
            merged[name] = torch.zeros_like(tgt)
            merged[name][:, : value.shape[1]] = value
            widened.append(name)
    model.load_state_dict(merged)
    return widened


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
