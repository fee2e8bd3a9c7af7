"""graft-cpu plus cheap fine-resolution matching cues: `FineStereo`, a GraftStereo whose update
operator also sees fixed or learned matching scores on a grid finer than its features (the
candidates of the architecture search, models/default-recipe/ARCH_SEARCH.md; the shipped
default is `candidates()["census2"]`, graft-cpu plus a fixed census matching cost). The census
term is part of the export contract, CONTRACT.md "Fine matching terms".

The GRU, context and the learned correlation pyramid stay exactly graft-cpu's (features at
1/16 of the frame, one GRU level, hidden 32). A candidate adds one or more *fine matching
terms*, each a 1-D matching score looked up around the current disparity on a finer grid
and folded onto the 1/16 GRU grid by space-to-depth, so that the update operator sees the
fine cost curve of every fine pixel of its 16x16 block. Nothing else changes, so the
per-iteration cost stays the step's MAC budget plus a small lookup.

Fine term (FineSpec), for a fine grid of `stride` frame pixels (s = 16 / stride fine pixels
per GRU cell and axis):

    disp_f[y, x] = s * disp[y // s, x // s]            (nearest, fine-grid pixels)
    p = x - disp_f[y, x] + k,  k = -r..r
    tap_k[y, x]  = (1 - a) * S(y, x, floor(p)) + a * S(y, x, floor(p) + 1),  a = p - floor(p)
                   (S = 0 where the right index is outside [0, W_f - 1])
    taps [B, 2r+1, H_f, W_f] -> PixelUnshuffle(s) -> [B, (2r+1)*s*s, H_c, W_c]
    (channel = k_index * s*s + a * s + b, a/b = row/column inside the cell)

and the update graph's `corr` input is [coarse pyramid taps ; fine term 1 ; fine term 2 ...].

kind "census": S = 1 - 2 * popcount(cL(y, x) ^ cR(y, x')) / nbits, the census codes of a
    grey image (sum of R, G, B of the 0..255 frame, average-pooled by `stride`), window
    `window` x `window` around the centre, bit = neighbour > centre (replicate border),
    nbits = window^2 - 1 (24 for 5x5: one u32 per pixel). Fixed, untrained: the Rust engine
    would compute the codes of both images once per frame (no ONNX) and do the lookup with
    popcounts. Here it is written as <±1 codes> / nbits, which is the same number.
kind "learned": S = <fL(y, x), fR(y, x')> / sqrt(dim), fL/fR from a thin head
    (3x3 conv + ReLU + 1x1 conv) on trunk layer `source` of both images, exported by
    encoder.onnx either as the features (on-the-fly dot products in Rust) or, at 1/8 of the
    frame, as the all-pairs volume [H_f, W_f, W_f] (then the lookup is exactly the existing
    CorrBlock1D lookup of one level, at disp_f).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F

from .anytime import Damping
from .config import GraftConfig, graft_cpu
from .corr import corr_pyramid, correlation_volume, lookup
from .extractor import trunk_strides
from .model import Encoded, GraftStereo, load_checkpoint

KINDS = ("census", "learned")


@dataclass(frozen=True)
class FineSpec:
    kind: str
    stride: int  # frame pixels per fine-grid pixel
    radius: int
    window: int = 5  # census only
    source: str = "layer2"  # learned only: trunk output feeding the head
    dim: int = 32  # learned only: feature channels

    @property
    def taps(self) -> int:
        return 2 * self.radius + 1


@dataclass(frozen=True)
class FineConfig:
    name: str
    base: GraftConfig
    fine: tuple[FineSpec, ...] = ()
    note: str = ""

    def cells(self, spec: FineSpec) -> int:
        """Fine pixels per GRU cell and axis."""
        s = self.base.feature_stride // spec.stride
        assert s * spec.stride == self.base.feature_stride and s >= 1
        return s

    @property
    def fine_channels(self) -> int:
        return sum(spec.taps * self.cells(spec) ** 2 for spec in self.fine)

    @property
    def corr_channels(self) -> int:
        return self.base.corr_channels + self.fine_channels

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "base": self.base.to_dict(),
                "fine": [asdict(f) for f in self.fine], "note": self.note}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "FineConfig":
        return cls(name=d["name"], base=GraftConfig.from_dict(d["base"]),
                   fine=tuple(FineSpec(**f) for f in d["fine"]), note=d.get("note", ""))


# ---------------------------------------------------------------------------------------
# candidates
def candidates() -> dict[str, FineConfig]:
    cpu = graft_cpu()
    c4 = FineSpec("census", stride=4, radius=3, window=5)
    c2 = FineSpec("census", stride=2, radius=2, window=5)
    l8 = FineSpec("learned", stride=8, radius=4, source="layer2", dim=32)
    l4 = FineSpec("learned", stride=4, radius=3, source="layer1", dim=16)
    return {
        "base": FineConfig("base", cpu, (), "graft-cpu as shipped (reference)"),
        "census4": FineConfig("census4", cpu, (c4,),
                               "+ fixed 5x5 census at 1/4 of the frame, r=3 (7 taps x 16 sub-pixels)"),
        "census2": FineConfig("census2", cpu, (c2,),
                               "+ fixed 5x5 census at 1/2 of the frame, r=2 (5 taps x 64 sub-pixels)"),
        "fcorr8": FineConfig("fcorr8", cpu, (l8,),
                              "+ learned 32-d correlation at 1/8 of the frame (head on layer2), r=4"),
        "fcorr4": FineConfig("fcorr4", cpu, (l4,),
                              "+ learned 16-d correlation at 1/4 of the frame (head on layer1), r=3"),
        "census4-fcorr8": FineConfig("census4-fcorr8", cpu, (c4, l8),
                                      "census4 and fcorr8 together"),
    }


# ---------------------------------------------------------------------------------------
# fine matching pieces
def census_codes(img: torch.Tensor, stride: int, window: int) -> torch.Tensor:
    """[B, 3, H, W] 0..255 -> [B, window^2-1, H/stride, W/stride] of ±1 (1 = neighbour >
    centre) on the stride-pooled grey image."""
    # The sum of R, G, B (not the mean): integers, and pooling divides by a power of two, so
    # every value is exact and the comparisons below are bit-for-bit what the Rust engine
    # computes on integer sums (the mean's rounding could break exact ties either way).
    grey = img.float().sum(dim=1, keepdim=True)
    if stride > 1:
        grey = F.avg_pool2d(grey, stride, stride=stride)
    h, w = grey.shape[-2:]
    r = window // 2
    padded = F.pad(grey, (r, r, r, r), mode="replicate")
    bits = []
    for dy in range(window):
        for dx in range(window):
            if dy == r and dx == r:
                continue
            bits.append(padded[:, :, dy:dy + h, dx:dx + w] > grey)
    return torch.cat(bits, dim=1).float() * 2 - 1


def fine_disparity(disp: torch.Tensor, s: int) -> torch.Tensor:
    """Coarse disparity (GRU-grid px) -> fine grid, nearest, in fine-grid px."""
    if s == 1:
        return disp
    return disp.repeat_interleave(s, dim=-2).repeat_interleave(s, dim=-1) * s


def fine_lookup(fl: torch.Tensor, fr: torch.Tensor, disp_f: torch.Tensor, radius: int,
                scale: float) -> torch.Tensor:
    """On-the-fly 1-D matching scores S = scale * <fl(y,x), fr(y,p)> at p = x - disp_f + k,
    linear between floor(p) and floor(p)+1, 0 outside. Returns [B, 2r+1, H, W]."""
    b, c, h, w = fl.shape
    taps = 2 * radius + 1
    x = torch.arange(w, device=fl.device, dtype=torch.float32)
    k = torch.arange(-radius, radius + 1, device=fl.device, dtype=torch.float32)
    pos = (x.view(1, 1, w) - disp_f[:, 0].float()).unsqueeze(-1) + k  # [B, H, W, T]
    left = torch.floor(pos)
    frac = pos - left
    i0 = left.long()

    def at(idx: torch.Tensor) -> torch.Tensor:
        inside = (idx >= 0) & (idx <= w - 1)
        flat = idx.clamp(0, w - 1).reshape(b, 1, h, w * taps).expand(b, c, h, w * taps)
        g = torch.gather(fr, 3, flat).view(b, c, h, w, taps)
        score = (fl.unsqueeze(-1) * g).sum(dim=1) * scale  # [B, H, W, T]
        return torch.where(inside, score, torch.zeros_like(score))

    out = (1 - frac) * at(i0) + frac * at(i0 + 1)
    return out.permute(0, 3, 1, 2).contiguous()


class FineHead(nn.Module):
    def __init__(self, in_ch: int, dim: int):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, dim, 3, padding=1)
        self.conv2 = nn.Conv2d(dim, dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(F.relu(self.conv1(x)))


def layer_stride(cfg: GraftConfig, source: str) -> int:
    stem, s1, s2, s3 = trunk_strides(cfg)
    base = cfg.input_downscale * stem
    return {"stem": base, "layer1": base * s1, "layer2": base * s1 * s2,
            "layer3": base * s1 * s2 * s3}[source]


def layer_channels(cfg: GraftConfig, source: str) -> int:
    c0, c1, c2, c3 = cfg.trunk_dims
    return {"stem": c0, "layer1": c1, "layer2": c2, "layer3": c3}[source]


@dataclass
class FineEncoded(Encoded):
    fine: list[tuple[torch.Tensor, torch.Tensor]] = field(default_factory=list)


# ---------------------------------------------------------------------------------------
class FineStereo(GraftStereo):
    """GraftStereo (shared backbone, 1 GRU level) + fine matching terms."""

    def __init__(self, fcfg: FineConfig):
        super().__init__(fcfg.base)
        cfg = fcfg.base
        assert cfg.shared_backbone, "the fine-term candidates use the shared backbone"
        self.fcfg = fcfg
        if fcfg.fine_channels:
            m = cfg.motion
            self.update_block.encoder.convc1 = nn.Conv2d(fcfg.corr_channels, m.corr1, 1, padding=0)
        heads = {}
        for i, spec in enumerate(fcfg.fine):
            assert spec.kind in KINDS
            fcfg.cells(spec)
            if spec.kind == "learned":
                assert layer_stride(cfg, spec.source) == spec.stride, (spec, layer_stride(cfg, spec.source))
                heads[str(i)] = FineHead(layer_channels(cfg, spec.source), spec.dim)
        self.fine_heads = nn.ModuleDict(heads)

    def blank_with_config(self, cfg: GraftConfig) -> "FineStereo":
        return FineStereo(replace(self.fcfg, base=cfg))

    def save(self, path: str, **extra) -> None:
        save_fine(self, path, **extra)

    def _trunk(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        c = self.cnet
        if c.space_to_depth is not None:
            x = c.space_to_depth(x)
        stem = c.relu1(c.norm1(c.conv1(x)))
        l1 = c.layer1(stem)
        l2 = c.layer2(l1)
        l3 = c.layer3(l2)
        return {"stem": stem, "layer1": l1, "layer2": l2, "layer3": l3}

    def encode(self, left, right, left_xyz=None, right_xyz=None, images_pooled=False) -> FineEncoded:
        cfg = self.cfg
        img1 = self.prepare_image(left, left_xyz, images_pooled)
        img2 = self.prepare_image(right, right_xyz, images_pooled)
        batch = img1.shape[0]
        feats = self._trunk(torch.cat([img1, img2], dim=0))
        x = feats["layer3"][:batch]
        levels = [[head(x) for head in self.cnet.outputs08]]
        fmap1, fmap2 = self.conv2(feats["layer3"]).split(batch, dim=0)
        hidden = [torch.tanh(level[0]) for level in levels]
        context = [
            tuple(conv(torch.relu(level[1])).split(conv.out_channels // 3, dim=1))
            for level, conv in zip(levels, self.context_zqr_convs)
        ]
        pyramid = corr_pyramid(correlation_volume(fmap1, fmap2), cfg.corr_levels)
        fine = []
        for i, spec in enumerate(self.fcfg.fine):
            if spec.kind == "census":
                with torch.no_grad():
                    fine.append((census_codes(left, spec.stride, spec.window),
                                 census_codes(right, spec.stride, spec.window)))
            else:
                f = self.fine_heads[str(i)](feats[spec.source])
                fine.append(tuple(f.split(batch, dim=0)))
        return FineEncoded(pyramid=pyramid, hidden=hidden, context=context, fine=fine)

    def fine_taps(self, enc: FineEncoded, disp: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for spec, (fl, fr) in zip(self.fcfg.fine, enc.fine):
            s = self.fcfg.cells(spec)
            scale = 1.0 / fl.shape[1] if spec.kind == "census" else 1.0 / math.sqrt(fl.shape[1])
            taps = fine_lookup(fl, fr, fine_disparity(disp, s), spec.radius, scale)
            out.append(F.pixel_unshuffle(taps, s) if s > 1 else taps)
        return out

    def all_taps(self, enc: FineEncoded, disp: torch.Tensor) -> torch.Tensor:
        coarse = lookup(enc.pyramid, disp, self.cfg.corr_radius)
        return torch.cat([coarse, *self.fine_taps(enc, disp)], dim=1)

    def forward(self, left, right, init_disp=None, iters=12, left_xyz=None, right_xyz=None,
                test_mode=False, return_all=None, damping: Damping | None = None):
        stride = self.cfg.feature_stride
        if left.shape[-2] % stride or left.shape[-1] % stride:
            raise ValueError(f"input H and W must be multiples of {stride}")
        enc = self.encode(left, right, left_xyz, right_xyz)
        hidden = enc.hidden
        disp = self.initial_disparity(init_disp, hidden[0])
        predictions = []
        for itr in range(iters):
            disp = disp.detach()
            corr = self.all_taps(enc, disp)
            new_hidden, delta = self.step(hidden, enc.context, corr, disp)
            # The model's damping, as graftd's loop applies it (CONTRACT.md §4): the step's
            # change of the hidden states (the upsampling mask's source) and of the disparity.
            scale = 1.0 if damping is None else damping.scale(itr)
            if scale < 1.0:
                hidden = [h + scale * (n - h) for h, n in zip(hidden, new_hidden)]
                delta = delta * scale
            else:
                hidden = new_hidden
            disp = disp + delta.float()
            keep = (return_all is not None and (itr + 1) in return_all) or (
                return_all is None and (not test_mode or itr == iters - 1))
            if keep:
                predictions.append(self.upsample(hidden[0], disp))
        return predictions


FINE_FORMAT = "graft-fine-checkpoint"
# The committed checkpoints (models/default, models/full, checkpoints/) carry the old names: they load as they are.
OLD_FORMATS = {"graft-probe-checkpoint": "probe_config"}


def save_fine(model: FineStereo, path: str, **extra) -> None:
    torch.save({"format": FINE_FORMAT, "fine_config": json.dumps(model.fcfg.to_dict()),
                "model": model.state_dict(), **extra}, path)


def _config_key(data: Any) -> str | None:
    """The key of the FineConfig JSON in a checkpoint of this module's format, else None."""
    if not isinstance(data, dict):
        return None
    fmt = data.get("format")
    return "fine_config" if fmt == FINE_FORMAT else OLD_FORMATS.get(fmt)


def is_fine_checkpoint(path: str) -> bool:
    """Whether `path` is a checkpoint of this module's format (a GraftStereo with fine terms)."""
    return _config_key(torch.load(str(path), map_location="cpu", weights_only=True)) is not None


def load_any(path: str) -> GraftStereo:
    """Either kind of this repo's checkpoint: a FineStereo (fine terms) or a GraftStereo."""
    return load_fine(path) if is_fine_checkpoint(path) else load_checkpoint(path)


def load_fine(path: str) -> FineStereo:
    data = torch.load(path, map_location="cpu", weights_only=True)
    key = _config_key(data)
    if key is None:
        raise ValueError(f"{path}: not a graft_models.fine checkpoint")
    model = FineStereo(FineConfig.from_dict(json.loads(data[key])))
    model.load_state_dict(data["model"])
    return model.eval()
