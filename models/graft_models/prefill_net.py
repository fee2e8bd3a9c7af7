"""PrefillNet: the neural depth pre-fill of GRAFT-Stereo, a small CPU-sized
stand-in for the paper's 3.26M-parameter NLSPN-inspired completion network (paper §4.2,
Fig. "neural network architecture for depth pre-filling"; Park et al., "Non-Local Spatial
Propagation Network for Depth Completion", ECCV 2020).

    image [1,3,H,W] RGB 0..255 + sparse_depth [1,1,H,W] metres (0 = none)
        -> depth [1,1,H,W] metres, confidence [1,1,H,W] in (0, 1]

H, W: multiples of PAD_MULTIPLE (32); the caller pads (image: edge replication, sparse
depth: zeros). Everything runs at 1/4 resolution:

1. Inputs at 1/4: the image through a learned 4x4 / stride-4 conv (+BN, which absorbs
   RAFT-Stereo's 2*(x/255)-1; cheaper in ONNX Runtime than AvgPool + normalise + a 3x3
   conv); the sparse depth as each 4x4 block's largest depth (one MaxPool; with a few
   hundred points a block rarely holds two), valid where > 0.1 m (IP-Basic's threshold),
   plus that validity mask.
2. A dense guess (dilation_guess): IP-Basic-style closest-wins dilation at 1/4 (4 x 7x7
   max filters of the inverted depth), then, where that leaves cells empty, a valid-mean
   pyramid to 1/8, 1/16, 1/32 filled coarse to fine (pyramid_guess; the frame's mean depth
   where even 1/32 has no point). Cheap, dense, exportable (MaxPool, AveragePool, Resize).
3. A 4-level U-Net (1/4..1/32, widths 8/16/32/48, additive skips, Conv-BN-ReLU, folded by
   ONNX Runtime) on [rgb features, mask, log sparse depth, log guess] predicts (1x1 head) a
   log-depth residual over the guess, the confidence logit z and 8 propagation affinities.
4. NLSPN-flavoured refinement (light): `prop_steps` steps of 3x3 propagation with the
   learned affinities, normalised NLSPN-style (sum |a| <= 1, the centre keeps the rest),
   each neighbour weighted by its confidence; cells with a LiDAR point are reset to it after
   every step (NLSPN's "preserve").
5. Bilinear upsampling of depth and confidence to H x W. The input points are NOT
   re-inserted by the network (a full-resolution Where costs ~1-2 ms in ONNX Runtime): the
   caller writes its own depth, confidence 1, at its ~300 points (keep_points() here).

Confidence: the head predicts the scale b of a Laplace distribution of the depth error,
b = B0 * exp(s) with s = softplus(-z) >= 0 (z: the head's output) and B0 = 0.05 m (the
floor of b), trained with the Laplace NLL |d - gt| / B0 * exp(-s) + s (up to a constant).
confidence = exp(-s) = sigmoid(z) = B0 / b in (0, 1]: higher = smaller expected absolute
depth error (metres); it ranks pixels for early fusion (paper: the top-1000 confident
points). Pixels without ground truth (sky, > 80 m) are trained towards low confidence
(prefill_loss), so they rank last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


PAD_MULTIPLE = 32
SCALE = 4  # the network's working resolution is 1/SCALE
VALID_THRESHOLD = 0.1  # metres; ipbasic.VALID_THRESHOLD
B0 = 0.05  # metres: the Laplace scale at confidence 1
LOG_REF = math.log(15.0)  # log-depth inputs are centred on 15 m
MIN_DEPTH, MAX_DEPTH = 0.5, 250.0  # output clamp (metres)
INVERT = 300.0  # metres: dilation_guess works on INVERT - depth (> MAX_DEPTH)
NO_TARGET_ERROR = 20.0  # metres: the error assumed at pixels without ground truth (prefill_loss)


@dataclass(frozen=True)
class PrefillConfig:
    channels: tuple[int, ...] = (16, 24, 32, 48)  # at 1/4, 1/8, 1/16, 1/32
    prop_steps: int = 3

    def to_dict(self) -> dict:
        return {"channels": list(self.channels), "prop_steps": self.prop_steps}

    @classmethod
    def from_dict(cls, d: dict) -> "PrefillConfig":
        return cls(channels=tuple(d["channels"]), prop_steps=int(d["prop_steps"]))


def conv_bn(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def valid_mean_pool(x: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """2x2 mean of x over known cells; (mean, known) at half resolution."""
    total = F.avg_pool2d(x * known, 2)
    count = F.avg_pool2d(known, 2)
    k = (count > 0).to(x.dtype)
    return total / count.clamp(min=1e-6) * k, k


def pyramid_guess(d4: torch.Tensor, m4: torch.Tensor, levels: int = 3) -> torch.Tensor:
    """Dense coarse fill of a sparse 1/4 map (see the module docstring, step 2)."""
    ds, ms = [d4], [m4]
    for _ in range(levels):
        d, m = valid_mean_pool(ds[-1], ms[-1])
        ds.append(d)
        ms.append(m)
    n = m4.sum(dim=(2, 3), keepdim=True)
    frame_mean = (d4 * m4).sum(dim=(2, 3), keepdim=True) / n.clamp(min=1) + (n == 0).to(d4.dtype) * 15.0
    g = ms[-1] * ds[-1] + (1 - ms[-1]) * frame_mean
    for d, m in zip(reversed(ds[:-1]), reversed(ms[:-1])):
        g = F.interpolate(g, scale_factor=2.0, mode="nearest")
        g = m * d + (1 - m) * g
    return g


def dilation_guess(d4: torch.Tensor, m4: torch.Tensor, kernel: int = 7, reps: int = 4) -> torch.Tensor:
    """IP-Basic's core idea at 1/4 (Ku et al. 2018): dilate the inverted depth
    (INVERT - d, so the closest point wins) into empty cells, `reps` times with a
    `kernel` x `kernel` max filter; cells still empty take pyramid_guess. On the graft-sim
    validation frames (300 points) this guess alone has a depth MAE of 3.0 m, the pyramid
    alone 7.9 m, IP-Basic 2.7 m."""
    inv = m4 * (INVERT - d4)
    for _ in range(reps):
        inv = torch.where(inv > 0, inv, F.max_pool2d(inv, kernel, 1, kernel // 2))
    m = (inv > 0).to(d4.dtype)
    return m * (INVERT - inv) + (1 - m) * pyramid_guess(d4, m4)


class PrefillNet(nn.Module):
    def __init__(self, cfg: PrefillConfig = PrefillConfig()):
        super().__init__()
        self.cfg = cfg
        c = cfg.channels
        # image -> c0 - 3 channels at 1/4; with the 3 depth channels: c0 at 1/4
        self.rgb_stem = nn.Sequential(nn.Conv2d(3, c[0] - 3, SCALE, SCALE, bias=False),
                                      nn.BatchNorm2d(c[0] - 3), nn.ReLU(inplace=True))
        self.down = nn.ModuleList(
            [nn.Sequential(conv_bn(c[i], c[i + 1], 2), conv_bn(c[i + 1], c[i + 1])) for i in range(len(c) - 1)]
        )
        # decoder: 1x1 to the finer width, nearest 2x, add the skip, one 3x3 conv
        self.lateral = nn.ModuleList([nn.Conv2d(c[i + 1], c[i], 1) for i in range(len(c) - 1)])
        self.fuse = nn.ModuleList([conv_bn(c[i], c[i]) for i in range(len(c) - 1)])
        # head: log-depth residual, confidence logit, 8 affinities
        self.head = nn.Conv2d(c[0], 2 + (8 if cfg.prop_steps else 0), 1)
        shifts = torch.zeros(9, 1, 3, 3)
        shifts.view(9, 9)[torch.arange(9), torch.arange(9)] = 1.0
        self.register_buffer("shifts", torch.cat([shifts[:4], shifts[5:]]), persistent=False)
        nn.init.zeros_(self.head.weight)  # start at the guess, confidence 0.5
        nn.init.zeros_(self.head.bias)

    def forward_quarter(self, image: torch.Tensor, sparse: torch.Tensor):
        """-> depth, confidence at 1/4 resolution."""
        # Sparse depth at 1/4: the block's largest depth (one MaxPool over the frame; with a
        # few hundred points a 4x4 block rarely holds two); valid where > 0.1 m.
        d4 = F.max_pool2d(sparse, SCALE)
        m4 = (d4 > VALID_THRESHOLD).to(d4.dtype)
        d4 = d4 * m4
        d4 = d4.clamp(max=MAX_DEPTH)
        guess = dilation_guess(d4, m4)
        log_guess = torch.log(guess.clamp(min=MIN_DEPTH))
        log_sparse = m4 * (torch.log(d4.clamp(min=MIN_DEPTH)) - LOG_REF)
        # The image: a learned 4x4/stride-4 conv on the raw 0..255 values; BN absorbs
        # RAFT-Stereo's 2*(x/255)-1 (it is affine), so no full-resolution normalisation op.
        x = torch.cat([self.rgb_stem(image), m4, log_sparse, log_guess - LOG_REF], dim=1)
        skips = [x]
        for down in self.down:
            x = down(x)
            skips.append(x)
        for i in reversed(range(len(self.lateral))):
            x = F.interpolate(self.lateral[i](x), scale_factor=2.0, mode="nearest") + skips[i]
            x = self.fuse[i](x)
        out = self.head(x)
        log_d = (log_guess + out[:, 0:1]).clamp(math.log(MIN_DEPTH), math.log(MAX_DEPTH))
        depth = torch.exp(log_d)
        conf = torch.sigmoid(out[:, 1:2])  # = exp(-s), s = softplus(-z) >= 0; one cheap op
        if self.cfg.prop_steps:
            depth = self.propagate(depth, conf, out[:, 2:10], d4, m4)
        return depth, conf

    def propagate(self, depth, conf, aff, d4, m4):
        """NLSPN-style refinement: d <- a_c * d + sum_q a_q * d_q over the 8 neighbours,
        a_q = conf_q * w_q / max(1, sum |conf * w|), a_c = 1 - sum a_q; LiDAR cells reset.
        The neighbours come from one fixed one-hot 3x3 conv (zero outside the frame): far
        cheaper in ONNX Runtime than pad + 8 slices + concat."""
        conf_n = F.conv2d(conf, self.shifts, padding=1)
        w = torch.tanh(aff) * conf_n
        w = w / (w.abs().sum(dim=1, keepdim=True).clamp(min=1.0))
        centre = 1.0 - w.sum(dim=1, keepdim=True)
        for _ in range(self.cfg.prop_steps):
            n = F.conv2d(depth, self.shifts, padding=1)
            depth = centre * depth + (w * n).sum(dim=1, keepdim=True)
            depth = m4 * d4 + (1 - m4) * depth
        return depth

    def forward(self, image: torch.Tensor, sparse_depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (depth, confidence) at H x W, both bilinear upsamplings of the 1/4 maps
        (confidence = sigmoid(z) = exp(-s) at 1/4, then upsampled). The input points are not re-inserted
        (see keep_points): a full-resolution Where costs more than the caller's O(points) write."""
        depth4, conf4 = self.forward_quarter(image, sparse_depth)
        up = lambda x: F.interpolate(x, scale_factor=float(SCALE), mode="bilinear", align_corners=False)  # noqa: E731
        return up(depth4), up(conf4)


def keep_points(depth: torch.Tensor, confidence: torch.Tensor, sparse_depth: torch.Tensor):
    """What the caller does with the graph's output: input pixels (> 0.1 m) keep their depth,
    with confidence 1."""
    known = sparse_depth > VALID_THRESHOLD
    return torch.where(known, sparse_depth, depth), torch.where(known, torch.ones_like(confidence), confidence)


def laplace_nll(depth: torch.Tensor, confidence: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor,
                l1_weight: float = 0.0) -> torch.Tensor:
    """Mean over valid pixels of |d - gt| / B0 * exp(-s) + s with s = -log(confidence): the
    Laplace NLL with scale b = B0 e^s (up to log(2 B0)); plus l1_weight * |d - gt| in metres
    (keeps hard pixels learning: the NLL alone down-weights them by 1/b)."""
    err = (depth - gt).abs()[valid]
    conf = confidence[valid].clamp(min=1e-12)
    loss = (err / B0 * conf - torch.log(conf)).mean()
    if l1_weight:
        loss = loss + l1_weight * err.mean()
    return loss


def prefill_loss(depth: torch.Tensor, confidence: torch.Tensor, gt: torch.Tensor, max_depth: float = 80.0,
                 l1_weight: float = 0.0) -> torch.Tensor:
    """The training loss: laplace_nll on pixels with a target (0.1 m < gt <= max_depth);
    pixels without one (sky, beyond max_depth) get the NLL's confidence part with a fixed
    error NO_TARGET_ERROR, so their confidence goes to ~B0 / NO_TARGET_ERROR and they rank
    last for early fusion. Each part is weighted by its share of the pixels."""
    valid = (gt > VALID_THRESHOLD) & (gt <= max_depth)
    frac = valid.float().mean()
    loss = frac * laplace_nll(depth, confidence, gt, valid, l1_weight) if bool(valid.any()) else depth.sum() * 0
    if not bool(valid.all()):
        conf = confidence[~valid].clamp(min=1e-12)
        loss = loss + (1 - frac) * (NO_TARGET_ERROR / B0 * conf - torch.log(conf)).mean()
    return loss


def param_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_macs(model: PrefillNet, height: int, width: int) -> float:
    """Multiply-accumulates of every convolution at a padded frame size (norms, pooling,
    the guess pyramid and the propagation's ~8 MACs/pixel/step are left out)."""
    macs = {"n": 0.0}

    def hook(m: nn.Conv2d, _i, out):
        kh, kw = m.kernel_size
        macs["n"] += out.numel() * (m.in_channels // m.groups) * kh * kw

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            model.eval()(torch.rand(1, 3, height, width) * 255, torch.zeros(1, 1, height, width))
    finally:
        for h in handles:
            h.remove()
    return macs["n"]


CHECKPOINT_FORMAT = "graft-prefill-checkpoint"


def save_checkpoint(model: PrefillNet, path: str, **extra) -> None:
    torch.save({"format": CHECKPOINT_FORMAT, "config": model.cfg.to_dict(), "model": model.state_dict(), **extra}, path)


def load_checkpoint(path: str) -> PrefillNet:
    data = torch.load(path, map_location="cpu", weights_only=True)
    if data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a prefill checkpoint")
    model = PrefillNet(PrefillConfig.from_dict(data["config"]))
    model.load_state_dict(data["model"])
    return model.eval()
