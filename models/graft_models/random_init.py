"""Seeded random models for tests, golden vectors and cost measurements."""

from __future__ import annotations

import torch
import torch.nn as nn

from .config import GraftConfig
from .fine import FineConfig, FineStereo
from .model import GraftStereo


def random_model(cfg: GraftConfig | FineConfig, seed: int = 0) -> GraftStereo:
    """A model with seeded weights and non-trivial BatchNorm statistics (fresh BatchNorm is
    the identity, which would hide a wrong fold or a missing norm in the exported graph).
    A FineConfig gives the GraftStereo with its fine matching terms (graft_models.fine)."""
    torch.manual_seed(seed)
    model = FineStereo(cfg) if isinstance(cfg, FineConfig) else GraftStereo(cfg)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_((torch.rand(n, generator=g) - 0.5) * 0.4)
                m.running_var.copy_(0.5 + torch.rand(n, generator=g))
                m.weight.copy_(0.5 + torch.rand(n, generator=g))
                m.bias.copy_((torch.rand(n, generator=g) - 0.5) * 0.4)
    return model.eval()
