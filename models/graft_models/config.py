"""Configuration of the GRAFT model family (RAFT-Stereo and cheaper members of it).

The first block of fields are RAFT-Stereo's own command-line options (same names and
defaults as princeton-vl/RAFT-Stereo demo.py / train_stereo.py). The second block are graft
extensions; their defaults reproduce the official architecture exactly, so
`GraftConfig()` is RAFT-Stereo's default model and `realtime()` its realtime model.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

NORMS = ("batch", "instance", "group", "none")
STEMS = ("conv7", "space_to_depth")


@dataclass(frozen=True)
class MotionDims:
    """Channel widths of BasicMotionEncoder (core/update.py). Official: 64, 64, 64, 64, 128."""

    corr1: int = 64  # convc1, 1x1 on the looked-up correlation taps
    corr2: int = 64  # convc2, 3x3
    flow1: int = 64  # convf1, 7x7 on the 2-channel flow
    flow2: int = 64  # convf2, 3x3
    out: int = 128  # conv output + the 2 flow channels appended


@dataclass(frozen=True)
class GraftConfig:
    # --- RAFT-Stereo options -------------------------------------------------------------
    # Hidden (= context) widths per GRU level, FINEST level first (official code indexes
    # the list inconsistently; it only ever ships with all levels equal, so no checkpoint
    # can tell the difference).
    hidden_dims: tuple[int, ...] = (128, 128, 128)
    corr_levels: int = 4
    corr_radius: int = 4
    n_downsample: int = 2  # features at 1/2^n_downsample of the network's input
    n_gru_layers: int = 3
    slow_fast_gru: bool = False
    shared_backbone: bool = False
    context_norm: str = "batch"

    # --- graft extensions (defaults = official architecture) -----------------------------
    # The network runs on the frame average-pooled by this factor (1 or 2); its disparity
    # is upscaled back to the frame (and multiplied by the factor) in upsample.onnx.
    input_downscale: int = 1
    # "conv7": official 7x7 conv stem. "space_to_depth": PixelUnshuffle(stem_factor) then a
    # 3x3 conv; replaces the stem and layer1 resolution step with a lossless reshape.
    stem: str = "conv7"
    stem_factor: int = 2  # space_to_depth only: 2 or 4
    # Trunk widths: conv1, layer1, layer2, layer3 (layer4/5 at 1/16, 1/32 reuse layer3's).
    trunk_dims: tuple[int, int, int, int] = (64, 64, 96, 128)
    # Residual blocks per trunk layer (layer1..layer5). Official: 2 each; 0 skips a layer
    # (only allowed where the layer does not change resolution).
    layer_blocks: tuple[int, int, int, int, int] = (2, 2, 2, 2, 2)
    # Residual blocks before the final conv of the context heads (outputs08/16) and of
    # the shared-backbone feature head (conv2). Official: 1 each.
    context_head_blocks: int = 1
    feature_head_blocks: int = 1
    feature_dim: int = 256  # fnet / conv2 output channels (the correlation features)
    feature_norm: str = "instance"  # fnet / conv2 residual block norm
    motion: MotionDims = field(default_factory=MotionDims)
    flow_head_dim: int = 256
    mask_head_dim: int = 256
    # Early fusion: extra per-pixel channels (XYZ) concatenated to RGB.
    extra_channels: int = 0
    # Build every module the official code builds even if this config never runs it
    # (cnet layer4/5 + outputs16/32, gru16/gru32), so official checkpoints load strictly.
    official_layout: bool = True

    def __post_init__(self) -> None:
        if len(self.hidden_dims) < self.n_gru_layers:
            raise ValueError("hidden_dims must list at least n_gru_layers widths")
        if self.official_layout and len(self.hidden_dims) != 3:
            raise ValueError("official_layout builds all three GRU levels: give 3 hidden_dims")
        if not 1 <= self.n_gru_layers <= 3:
            raise ValueError("n_gru_layers must be 1, 2 or 3")
        if self.n_downsample not in (2, 3):
            raise ValueError("n_downsample must be 2 or 3")
        if self.input_downscale not in (1, 2):
            raise ValueError("input_downscale must be 1 or 2")
        if self.context_norm not in NORMS or self.feature_norm not in NORMS:
            raise ValueError(f"norms must be one of {NORMS}")
        if self.stem not in STEMS:
            raise ValueError(f"stem must be one of {STEMS}")
        if self.stem == "space_to_depth" and self.stem_factor not in (2, 4):
            raise ValueError("stem_factor must be 2 or 4")
        if self.context_head_blocks not in (0, 1) or self.feature_head_blocks not in (0, 1):
            raise ValueError("head blocks must be 0 or 1")
        if self.stem == "space_to_depth" and self.stem_factor > 2 ** self.n_downsample:
            raise ValueError("stem_factor cannot exceed 2^n_downsample")

    # --- derived quantities --------------------------------------------------------------
    @property
    def feature_stride(self) -> int:
        """Frame pixels per feature pixel (input downscale x 2^n_downsample)."""
        return self.input_downscale * 2**self.n_downsample

    @property
    def upsample_factor(self) -> int:
        """Convex upsampling factor, network input resolution / feature resolution."""
        return 2**self.n_downsample

    @property
    def pad_multiple(self) -> int:
        """Frames are padded to a multiple of this: RAFT-Stereo's 32, or more if needed so
        that every GRU level (feature grid halved per level) divides the frame exactly."""
        return max(32, self.feature_stride * 2 ** (self.n_gru_layers - 1))

    @property
    def corr_channels(self) -> int:
        return self.corr_levels * (2 * self.corr_radius + 1)

    @property
    def level_hidden_dims(self) -> tuple[int, ...]:
        return tuple(self.hidden_dims[: self.n_gru_layers])

    # --- (de)serialisation ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "GraftConfig":
        d = dict(d)
        if "motion" in d and isinstance(d["motion"], dict):
            d["motion"] = MotionDims(**d["motion"])
        for key in ("hidden_dims", "trunk_dims", "layer_blocks"):
            if key in d:
                d[key] = tuple(d[key])
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def replace(self, **changes: Any) -> "GraftConfig":
        return dataclasses.replace(self, **changes)


def raft_stereo_default() -> GraftConfig:
    """Official RAFT-Stereo default (raftstereo-sceneflow/middlebury/eth3d.pth)."""
    return GraftConfig()


def raft_stereo_realtime() -> GraftConfig:
    """Official realtime model (raftstereo-realtime.pth):
    --shared_backbone --n_downsample 3 --n_gru_layers 2 --slow_fast_gru."""
    return GraftConfig(shared_backbone=True, n_downsample=3, n_gru_layers=2, slow_fast_gru=True)


def graft_cpu() -> GraftConfig:
    """graft's CPU default: encoder <= 40 ms and one step <= 7 ms at 1248x384 on 2 cores
    with ONNX Runtime. Every choice below was measured against alternatives: see
    models/COST.md (regenerated by models/cost_report.py)."""
    return GraftConfig(
        hidden_dims=(32,),
        n_downsample=3,
        n_gru_layers=1,
        slow_fast_gru=False,
        shared_backbone=True,
        context_norm="batch",  # foldable into the convolutions at export
        input_downscale=2,  # the network sees a 2x average-pooled pair: features at 1/16
        stem="conv7",
        trunk_dims=(16, 16, 32, 48),
        layer_blocks=(1, 1, 1, 0, 0),
        context_head_blocks=0,
        feature_head_blocks=1,
        feature_dim=64,
        feature_norm="batch",
        motion=MotionDims(corr1=32, corr2=32, flow1=16, flow2=16, out=48),
        flow_head_dim=32,
        mask_head_dim=64,
        official_layout=False,
    )


PRESETS = {
    "raft-stereo": raft_stereo_default,
    "raft-stereo-realtime": raft_stereo_realtime,
    "graft-cpu": graft_cpu,
}


def preset(name: str) -> GraftConfig:
    try:
        return PRESETS[name]()
    except KeyError:
        raise KeyError(f"unknown preset {name!r}; known: {sorted(PRESETS)}") from None
