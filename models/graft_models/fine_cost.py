"""Cost of the fine-term candidates (graft_models.fine): MACs per stage, the Rust lookup's
work per iteration, and the graph wrappers the candidates' timings export (shared by
default-recipe/cost_candidates.py and default-recipe/check_parity.py)."""

from __future__ import annotations

import torch
import torch.nn as nn

from .corr import correlation_volume
from .fine import FineStereo

HEIGHT, WIDTH = 384, 1248


class FineEncoderGraph(nn.Module):
    def __init__(self, model: FineStereo):
        super().__init__()
        self.model = model

    def forward(self, left, right):
        m = self.model
        enc = m.encode(left, right)
        context = [t for level in enc.context for t in level]
        fine = []
        for spec, (fl, fr) in zip(m.fcfg.fine, enc.fine):
            if spec.kind != "learned":
                continue
            fine += [correlation_volume(fl, fr)] if spec.stride == 8 else [fl, fr]
        return (*[c[0] for c in enc.pyramid], *enc.hidden, *context, *fine)


class FineUpdateGraph(nn.Module):
    def __init__(self, model: FineStereo):
        super().__init__()
        self.model = model

    def forward(self, hidden0, cz, cr, cq, corr, disp):
        hidden, delta = self.model.step([hidden0], [(cz, cr, cq)], corr, disp)
        return (*hidden, delta)


def count(model: FineStereo, fn) -> float:
    total = {"macs": 0.0}

    def hook(module, _i, out):
        kh, kw = module.kernel_size
        total["macs"] += out.numel() * (module.in_channels // module.groups) * kh * kw

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            fn()
    finally:
        for h in hs:
            h.remove()
    return total["macs"]


def measure_static(model: FineStereo) -> dict:
    """MACs per stage at 1248x384 and the inputs of the update graph."""
    cfg, fcfg = model.cfg, model.fcfg
    left = torch.rand(1, 3, HEIGHT, WIDTH) * 255
    right = torch.roll(left, -32, dims=3)
    holder = {}

    def enc_fn():
        holder["enc"] = model.encode(left, right)

    enc_macs = count(model, enc_fn)
    enc = holder["enc"]
    _, hf, wf, _ = enc.pyramid[0].shape
    enc_macs += hf * wf * wf * cfg.feature_dim
    lookup_ops = 0.0  # Rust-side per iteration (multiply-adds or popcounts), fine terms only
    fine_desc = []
    for spec, (fl, fr) in zip(fcfg.fine, enc.fine):
        _, c, h, w = fl.shape
        if spec.kind == "learned" and spec.stride == 8:
            enc_macs += h * w * w * c
            lookup_ops += h * w * spec.taps * 2  # reads + lerp, like CorrBlock1D
            fine_desc.append(f"learned all-pairs volume [{h},{w},{w}] (1 level)")
        elif spec.kind == "learned":
            lookup_ops += h * w * spec.taps * 2 * c  # on-the-fly dot products
            fine_desc.append(f"learned features 2x[{c},{h},{w}], on-the-fly dots")
        else:
            lookup_ops += h * w * spec.taps * 2  # popcounts (xor + popcnt)
            fine_desc.append(f"census {spec.window}x{spec.window} codes 2x[{h},{w}] u32 (Rust)")
    disp = torch.rand(1, 1, hf, wf) * 4
    corr = model.all_taps(enc, disp)
    step_macs = count(model, lambda: model.step(enc.hidden, enc.context, corr, disp))
    up_macs = count(model, lambda: model.upsample(enc.hidden[0], disp))
    return {"enc_macs": enc_macs, "step_macs": step_macs, "up_macs": up_macs,
            "lookup_ops_fine": lookup_ops, "coarse_lookup_taps": hf * wf * cfg.corr_channels * 2,
            "params": sum(p.numel() for p in model.parameters()), "feature_hw": [hf, wf],
            "corr_channels": fcfg.corr_channels, "fine": fine_desc,
            "update_inputs": {"hidden0": enc.hidden[0], "cz": enc.context[0][0], "cr": enc.context[0][1],
                              "cq": enc.context[0][2], "corr": corr, "disp": disp},
            "images": (left, right)}
