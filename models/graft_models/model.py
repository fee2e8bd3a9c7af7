"""GraftStereo: RAFT-Stereo (core/raft_stereo.py) split into the three stages graft runs.

    encode()   once per frame  -> correlation pyramid, hidden states, context terms
    step()     per iteration   -> new hidden states, disparity increment
    upsample() when publishing -> full-resolution disparity

forward() chains them exactly as the official loop does, so training and the
exported graphs run the same code. Disparities are positive; RAFT-Stereo's flow is
minus the disparity, and step() converts at its boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn

from .config import GraftConfig
from .corr import corr_pyramid, correlation_volume, lookup
from .extractor import BasicEncoder, MultiBasicEncoder, feature_head
from .geometry import (
    convex_upsample,
    downscale_image,
    downscale_sparse,
    init_disparity_to_features,
    upscale_disparity,
)
from .update import BasicMultiUpdateBlock

Context = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


@dataclass
class Encoded:
    pyramid: list[torch.Tensor]  # per corr level: [B, H_f, W_f, W_f >> i]
    hidden: list[torch.Tensor]  # per GRU level, finest first: [B, h_l, H_f >> l, W_f >> l]
    context: list[Context]  # per GRU level: (cz, cr, cq), each shaped like hidden[l]


class GraftStereo(nn.Module):
    def __init__(self, cfg: GraftConfig):
        super().__init__()
        self.cfg = cfg
        dims = cfg.level_hidden_dims
        self.cnet = MultiBasicEncoder(cfg, norm_fn=cfg.context_norm)
        self.update_block = BasicMultiUpdateBlock(cfg)
        # The GRU gate convolutions' context part, run once per frame instead of per
        # iteration (raft_stereo.py).
        self.context_zqr_convs = nn.ModuleList(
            [nn.Conv2d(d, d * 3, 3, padding=1) for d in dims]
        )
        if cfg.shared_backbone:
            self.conv2 = feature_head(cfg, cfg.trunk_dims[3])
        else:
            self.fnet = BasicEncoder(cfg, output_dim=cfg.feature_dim, norm_fn=cfg.feature_norm)

    def blank_with_config(self, cfg: GraftConfig) -> "GraftStereo":
        """A freshly initialised model of this kind with `cfg` (subclasses that carry more
        than a GraftConfig keep the rest of theirs)."""
        return GraftStereo(cfg)

    def save(self, path: str, **extra) -> None:
        """This model's checkpoint in its own kind's format."""
        save_checkpoint(self, path, **extra)

    def freeze_bn(self) -> None:
        """RAFT-Stereo trains with BatchNorm frozen (train_stereo.py)."""
        for m in self.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eval()

    # ---------------------------------------------------------------------------------
    def prepare_image(self, img: torch.Tensor, xyz: torch.Tensor | None, images_pooled: bool = False) -> torch.Tensor:
        """0..255 RGB (+ extra channels) -> network input: the configured downscale, then
        RAFT-Stereo's 2*(x/255)-1 (both linear, so the order only changes rounding; pooling
        first normalises 4x fewer pixels). `images_pooled`: the image already is the pooled
        one (CONTRACT.md §1, `input.downscale_by = "engine"`); the XYZ channels never are."""
        pooled = img if images_pooled else downscale_image(img, self.cfg.input_downscale)
        x = 2 * (pooled / 255.0) - 1.0
        if self.cfg.extra_channels:
            if xyz is None:
                raise ValueError("this model takes extra input channels (left_xyz/right_xyz)")
            x = torch.cat([x, downscale_sparse(xyz, self.cfg.input_downscale)], dim=1)
        return x.contiguous()

    def encode(
        self,
        left: torch.Tensor,
        right: torch.Tensor,
        left_xyz: torch.Tensor | None = None,
        right_xyz: torch.Tensor | None = None,
        images_pooled: bool = False,
    ) -> Encoded:
        cfg = self.cfg
        img1 = self.prepare_image(left, left_xyz, images_pooled)
        img2 = self.prepare_image(right, right_xyz, images_pooled)
        batch = img1.shape[0]
        if cfg.shared_backbone:
            levels, trunk = self.cnet(
                torch.cat([img1, img2], dim=0), num_layers=cfg.n_gru_layers, dual_inp=True
            )
            fmap1, fmap2 = self.conv2(trunk).split(batch, dim=0)
        else:
            levels, _ = self.cnet(img1, num_layers=cfg.n_gru_layers)
            fmap1, fmap2 = self.fnet(torch.cat([img1, img2], dim=0)).split(batch, dim=0)
        hidden = [torch.tanh(level[0]) for level in levels]
        context = [
            tuple(conv(torch.relu(level[1])).split(conv.out_channels // 3, dim=1))
            for level, conv in zip(levels, self.context_zqr_convs)
        ]
        pyramid = corr_pyramid(correlation_volume(fmap1, fmap2), cfg.corr_levels)
        return Encoded(pyramid=pyramid, hidden=hidden, context=context)

    def step(
        self,
        hidden: list[torch.Tensor],
        context: list[Context],
        corr: torch.Tensor,
        disp: torch.Tensor,
    ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """One update iteration. corr: looked-up taps [B, levels*(2r+1), H_f, W_f];
        disp: [B, 1, H_f, W_f] positive, feature pixels. Returns (hidden, delta_disp)."""
        # Official flow = coords1 - coords0 = (-disparity, 0); its y stays 0 in stereo.
        flow = torch.cat([-disp, torch.zeros_like(disp)], dim=1)
        hidden, delta_flow = self.update_block.iteration(hidden, context, corr, flow)
        return hidden, -delta_flow[:, :1]  # the official loop zeroes delta_flow[:, 1]

    def upsample(self, hidden0: torch.Tensor, disp: torch.Tensor) -> torch.Tensor:
        """Feature-resolution disparity -> padded-frame resolution, in frame pixels."""
        mask = self.update_block.upsample_mask(hidden0)
        disp_net = convex_upsample(disp.float(), mask.float(), self.cfg.upsample_factor)
        return upscale_disparity(disp_net, self.cfg.input_downscale)

    def initial_disparity(self, init_disp: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
        """Full-res initial disparity (frame px, 0 = unknown) -> feature res (feature px);
        None -> RAFT-Stereo's zero initialisation."""
        b, _, h, w = like.shape
        if init_disp is None:
            return torch.zeros(b, 1, h, w, device=like.device, dtype=torch.float32)
        return init_disparity_to_features(init_disp.float(), self.cfg.feature_stride)

    # ---------------------------------------------------------------------------------
    def forward(
        self,
        left: torch.Tensor,
        right: torch.Tensor,
        init_disp: torch.Tensor | None = None,
        iters: int = 12,
        left_xyz: torch.Tensor | None = None,
        right_xyz: torch.Tensor | None = None,
        test_mode: bool = False,
    ) -> list[torch.Tensor]:
        """left/right: [B, 3, H, W] RGB 0..255, H and W multiples of cfg.pad_multiple
        (pad with geometry.InputPadder); init_disp: [B, 1, H, W] frame pixels or None.

        Returns the full-resolution positive disparity [B, 1, H, W] after every iteration
        (only the last one with test_mode), for RAFT-Stereo's sequence loss.
        """
        stride = self.cfg.feature_stride
        if left.shape[-2] % stride or left.shape[-1] % stride:
            raise ValueError(f"input H and W must be multiples of {stride}")
        enc = self.encode(left, right, left_xyz, right_xyz)
        hidden = enc.hidden
        disp = self.initial_disparity(init_disp, hidden[0])
        predictions = []
        for itr in range(iters):
            disp = disp.detach()  # as coords1.detach() in the official loop
            corr = lookup(enc.pyramid, disp, self.cfg.corr_radius)
            hidden, delta = self.step(hidden, enc.context, corr, disp)
            disp = disp + delta.float()
            if test_mode and itr < iters - 1:
                continue
            predictions.append(self.upsample(hidden[0], disp))
        return predictions


def strip_data_parallel_prefix(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Official checkpoints are saved from nn.DataParallel: keys start with 'module.'."""
    if state_dict and all(k.startswith("module.") for k in state_dict):
        return {k[len("module.") :]: v for k, v in state_dict.items()}
    return state_dict


CHECKPOINT_FORMAT = "graft-checkpoint"


def save_checkpoint(model: GraftStereo, path: str, **extra) -> None:
    """This repo's checkpoint: the config travels with the weights."""
    torch.save(
        {"format": CHECKPOINT_FORMAT, "config": model.cfg.to_dict(), "model": model.state_dict(), **extra},
        path,
    )


def load_checkpoint(path: str, cfg: GraftConfig | None = None, strict: bool = True) -> GraftStereo:
    """Build a model from this repo's checkpoint or from an official RAFT-Stereo .pth
    (a bare DataParallel state dict: pass its `cfg`, e.g. raft_stereo_realtime())."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(data, dict) and data.get("format") == CHECKPOINT_FORMAT:
        cfg = cfg or GraftConfig.from_dict(data["config"])
        state = data["model"]
    else:
        if cfg is None:
            raise ValueError(f"{path} carries no config (official checkpoint?): pass cfg")
        state = data
    model = GraftStereo(cfg)
    model.load_state_dict(strip_data_parallel_prefix(state), strict=strict)
    return model.eval()
