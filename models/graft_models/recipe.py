"""The training recipe shared by models/train.py, train_fusion.py, train_prefill.py and
default-recipe/train_fine.py: guidance sampling, crops and photometric jitter (`Sampler`),
RAFT-Stereo's sequence loss, one optimisation step, the training-time validation."""

from __future__ import annotations

import math

import numpy as np
import torch

from .data import MAX_DISP, SimDataset, prefill_disparity, uniform_sparse
from .geometry import InputPadder
from .model import GraftStereo

GUIDANCE_P = {"zero": 0.25, "naive": 0.15}  # the rest: ipbasic
BEAMS_P = 0.2
BEAM_SETTINGS = ("beams_4", "beams_8", "beams_16")
N_POINTS_RANGE = (100, 3000)


# ---------------------------------------------------------------------------------------
# loss
def sequence_weights(n: int, gamma: float = 0.9) -> list[float]:
    """RAFT-Stereo's weights (train_stereo.py): gamma adjusted to gamma^(15/(n-1)) so that
    any number of iterations spans the same range; the last prediction has weight 1."""
    if n == 1:
        return [1.0]
    g = gamma ** (15.0 / (n - 1))
    return [g ** (n - i - 1) for i in range(n)]


def sequence_loss(preds: list[torch.Tensor], gt: torch.Tensor, valid: torch.Tensor,
                  gamma: float = 0.9, settle: float = 0.0) -> tuple[torch.Tensor, dict]:
    """L1 on disparity over valid pixels, weighted over iterations. preds: list of [B,1,H,W].

    `settle` > 0 adds `settle * w_t * mean|p_t - p_(t-1)|` for each iteration of the second
    half: a late update must pay for itself. Why: with L1 alone the late iterations keep
    moving pixels by a fraction of a pixel, which leaves EPE flat but raises Bad1 from t = 8 to
    t = 16 (held-out and training frames alike); a move that lowers the L1 by more than
    `settle` times its size is still worth making, so with `settle` < 1 only jitter is priced out.
    """
    weights = sequence_weights(len(preds), gamma)
    loss = gt.new_zeros(())
    for w, p in zip(weights, preds):
        err = (p.float() - gt).abs()
        loss = loss + w * err[valid].mean()
    late_moves = []
    if settle > 0 and len(preds) > 1:
        for t in range(max(1, len(preds) // 2), len(preds)):
            move = (preds[t].float() - preds[t - 1].float()).abs()[valid].mean()
            loss = loss + settle * weights[t] * move
            late_moves.append(move.detach())
    with torch.no_grad():
        epe = (preds[-1].float() - gt).abs()[valid]
        metrics = {"epe": epe.mean().item(), "bad1": (epe > 1).float().mean().item() * 100,
                   "bad3": (epe > 3).float().mean().item() * 100}
        if late_moves:
            metrics["late_move"] = torch.stack(late_moves).mean().item()
    return loss, metrics


# ---------------------------------------------------------------------------------------
# data
def photometric(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per-image brightness, contrast, gamma jitter and a small per-channel colour gain."""
    x = img.astype(np.float32) / 255.0
    gamma = rng.uniform(0.8, 1.25)
    x = np.power(np.clip(x, 0, 1), gamma)
    contrast = rng.uniform(0.8, 1.2)
    x = (x - x.mean()) * contrast + x.mean()
    x = x * rng.uniform(0.8, 1.2) * rng.uniform(0.95, 1.05, size=3).astype(np.float32)
    return np.clip(x * 255.0, 0, 255).astype(np.float32)


def make_guidance(gt_crop: np.ndarray, mode: str, fb: float,
                  sparse: np.ndarray | None) -> np.ndarray:
    """Initial disparity (frame px, 0 = unknown) for one crop from its sparse points."""
    if mode == "zero":
        return np.zeros_like(gt_crop)
    if sparse is None:
        raise ValueError("make_guidance needs a sparse map for guided modes")
    if mode == "naive":
        return sparse
    if not (sparse > 0).any():
        return np.zeros_like(gt_crop)
    return prefill_disparity(sparse, fb)


class Sampler:
    """Random training samples (crop + augmentation + guidance) from a SimDataset."""

    def __init__(self, ds: SimDataset, crop: tuple[int, int], rng: np.random.Generator,
                 augment: bool = True):
        self.ds, self.crop, self.rng, self.augment = ds, crop, rng, augment
        self.beams = [s for s in BEAM_SETTINGS if ds.has_setting(s)]

    def draw_crop(self):
        """A random frame and crop: (fid, left, right, gt, (y0, x0), slices)."""
        rng = self.rng
        fid = self.ds.ids[rng.integers(len(self.ds))]
        left, right, gt = self.ds.left(fid), self.ds.right(fid), self.ds.disparity(fid)
        h, w = gt.shape
        ch, cw = self.crop
        y0 = int(rng.integers(0, h - ch + 1))
        x0 = int(rng.integers(0, w - cw + 1))
        sl = (slice(y0, y0 + ch), slice(x0, x0 + cw))
        return fid, left, right, gt, (y0, x0), sl

    def draw_sparse(self, fid: str, gt: np.ndarray, sl) -> np.ndarray:
        """The crop's sparse disparity: 4/8/16 beams (p=BEAMS_P) or N uniform GT pixels."""
        rng = self.rng
        gt_c = gt[sl]
        if self.beams and rng.uniform() < BEAMS_P:
            return self.ds.sparse(fid, self.beams[rng.integers(len(self.beams))])[sl]
        n_frame = math.exp(rng.uniform(math.log(N_POINTS_RANGE[0]), math.log(N_POINTS_RANGE[1])))
        frac = (gt_c > 0).sum() / max(1, (gt > 0).sum())
        n = int(rng.binomial(int(round(n_frame)), min(1.0, frac)))
        return uniform_sparse(gt_c, n, rng)

    def sample(self) -> dict[str, np.ndarray]:
        rng = self.rng
        fid, left, right, gt, _, sl = self.draw_crop()
        gt_c = gt[sl]
        u = rng.uniform()
        mode = "zero" if u < GUIDANCE_P["zero"] else (
            "naive" if u < GUIDANCE_P["zero"] + GUIDANCE_P["naive"] else "ipbasic")
        sparse = None if mode == "zero" else self.draw_sparse(fid, gt, sl)
        init = make_guidance(gt_c, mode, self.ds.focal_baseline(fid), sparse)
        l_c, r_c = left[sl], right[sl]
        if self.augment:
            l_c, r_c = photometric(l_c, rng), photometric(r_c, rng)
        return {
            "left": np.ascontiguousarray(l_c.transpose(2, 0, 1), np.float32),
            "right": np.ascontiguousarray(r_c.transpose(2, 0, 1), np.float32),
            "gt": gt_c[None].astype(np.float32),
            "init": init[None].astype(np.float32),
            "mode": mode,
        }

    def batch(self, n: int, device: torch.device) -> dict[str, torch.Tensor]:
        samples = [self.sample() for _ in range(n)]
        out = {k: torch.from_numpy(np.stack([s[k] for s in samples])).to(device)
               for k in ("left", "right", "gt", "init")}
        out["modes"] = [s["mode"] for s in samples]
        return out


# ---------------------------------------------------------------------------------------
# validation (a small set with its own seed; NOT the held-out evaluation set)
def load_val(ds: SimDataset, frames: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    items = []
    for fid in ds.ids[:frames]:
        gt = ds.disparity(fid)
        sparse = uniform_sparse(gt, 300, rng)
        items.append({
            "left": ds.left(fid).astype(np.float32), "right": ds.right(fid).astype(np.float32),
            "gt": gt, "init": {"zero": np.zeros_like(gt),
                               "ipbasic300": prefill_disparity(sparse, ds.focal_baseline(fid))},
        })
    return items


@torch.no_grad()
def validate(model: GraftStereo, items: list[dict], iters: int, device: torch.device) -> dict:
    was_training = model.training
    model.eval()
    res: dict[str, list[float]] = {}
    for it in items:
        h, w = it["gt"].shape
        padder = InputPadder(h, w, model.cfg.pad_multiple)
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
        left, right = padder.pad(t(it["left"].transpose(2, 0, 1))[None], t(it["right"].transpose(2, 0, 1))[None])
        gt = t(it["gt"])
        valid = (gt > 0) & (gt < MAX_DISP)
        for name, init in it["init"].items():
            (init_p,) = padder.pad(t(init)[None, None])
            pred = model(left, right, init_p, iters=iters, test_mode=True)[-1]
            err = (padder.unpad(pred)[0, 0] - gt).abs()[valid]
            res.setdefault(f"{name}_epe", []).append(err.mean().item())
            res.setdefault(f"{name}_bad1", []).append((err > 1).float().mean().item() * 100)
    model.train(was_training)
    return {k: float(np.mean(v)) for k, v in res.items()}


# ---------------------------------------------------------------------------------------
def parse_size(text: str) -> tuple[int, int]:
    h, w = text.lower().split("x")
    return int(h), int(w)


def autocast_ctx(device: torch.device, amp: str):
    if amp == "none":
        return torch.autocast(device.type, enabled=False)
    return torch.autocast(device.type, dtype=torch.bfloat16)


def train_step(model, optimizer, scheduler, batch, iters: int, amp: str, device, clip: float = 1.0,
               settle: float = 0.0):
    gt = batch["gt"]
    valid = (gt > 0) & (gt < MAX_DISP)
    with autocast_ctx(device, amp):
        # left_xyz / right_xyz: early fusion only (train_fusion.py); absent = None
        preds = model(batch["left"], batch["right"], batch["init"], iters=iters,
                      left_xyz=batch.get("left_xyz"), right_xyz=batch.get("right_xyz"))
    loss, metrics = sequence_loss(preds, gt, valid, settle=settle)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    metrics["loss"] = loss.item()
    return metrics
