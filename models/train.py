#!/usr/bin/env python3
"""Train a GRAFT model (default: preset graft-cpu) on graft-sim frames with LiDAR-guided
initialisation (GRAFT-Stereo late fusion), RAFT-Stereo's sequence loss, AdamW + one-cycle.

    target/release/graft-sim --out out/train5/train --frames 600 --seed 1 --guidance beams:4,beams:8,beams:16
    target/release/graft-sim --out out/train5/trainval --frames 8 --seed 2
    models/.venv/bin/python models/train.py --data out/train5/train --val out/train5/trainval \\
        --out out/train5/run --steps 4000
    # continue an interrupted run (same --out, same --steps):
    models/.venv/bin/python models/train.py ... --resume

Per sample: a random crop (frame resolution; the network downscales 2x itself), per-image
photometric jitter, and one guidance mode for the initial disparity:
  zero (p=0.25)   all-zero init (RAFT-Stereo's default),
  naive (p=0.15)  the sparse LiDAR disparities alone, 0 elsewhere,
  ipbasic (rest)  the sparse disparities pre-filled by IP-Basic fast_nearest (graftd's default).
The sparse points are N ground-truth pixels drawn uniformly, N log-uniform in 100..3000 per
frame (the crop gets its share N * valid_in_crop / valid_in_frame), or (p=0.2 of guided
samples) the projected points of 4/8/16 LiDAR beams written by `graft-sim --guidance`.
The pre-fill runs on the crop (only the points inside it), which makes it affordable.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


from graft_data import MAX_DISP, SimDataset, prefill_disparity, uniform_sparse
from graft_models import training
from graft_models.training import build_optim
from graft_models.config import PRESETS, GraftConfig, preset
from graft_models.geometry import InputPadder
from graft_models.model import CHECKPOINT_FORMAT, GraftStereo, save_checkpoint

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
                  gamma: float = 0.9) -> tuple[torch.Tensor, dict]:
    """L1 on disparity over valid pixels, weighted over iterations. preds: list of [B,1,H,W]."""
    weights = sequence_weights(len(preds), gamma)
    loss = gt.new_zeros(())
    for w, p in zip(weights, preds):
        err = (p.float() - gt).abs()
        loss = loss + w * err[valid].mean()
    with torch.no_grad():
        epe = (preds[-1].float() - gt).abs()[valid]
        metrics = {"epe": epe.mean().item(), "bad1": (epe > 1).float().mean().item() * 100,
                   "bad3": (epe > 3).float().mean().item() * 100}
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


def train_step(model, optimizer, scheduler, batch, iters: int, amp: str, device, clip: float = 1.0):
    gt = batch["gt"]
    valid = (gt > 0) & (gt < MAX_DISP)
    with autocast_ctx(device, amp):
        # left_xyz / right_xyz: early fusion only (train_fusion.py); absent = None
        preds = model(batch["left"], batch["right"], batch["init"], iters=iters,
                      left_xyz=batch.get("left_xyz"), right_xyz=batch.get("right_xyz"))
    loss, metrics = sequence_loss(preds, gt, valid)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    metrics["loss"] = loss.item()
    return metrics


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="graft-sim training folder")
    p.add_argument("--val", type=Path, help="graft-sim validation folder (own seed; not the held-out test set)")
    p.add_argument("--val-frames", type=int, default=8)
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints + log.jsonl")
    p.add_argument("--config", default="graft-cpu", help=f"preset ({', '.join(PRESETS)}) or GraftConfig JSON")
    p.add_argument("--steps", type=int, default=4000, help="total steps (fixes the one-cycle schedule)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--crop", type=parse_size, default=(256, 640), help="HxW at frame resolution")
    p.add_argument("--iters", type=int, default=8)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--wd", type=float, default=1e-5)
    p.add_argument("--pct-start", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=1234)
    p.add_argument("--amp", choices=("bf16", "none"), default="none",
                   help="bf16 autocast; measured 6x SLOWER than fp32 for graft-cpu on this CPU, so off")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--ckpt-minutes", type=float, default=5.0)
    p.add_argument("--log-every", type=int, default=20)
    p.add_argument("--stop-after-minutes", type=float, default=None,
                   help="save and exit after this much wall time in this invocation (resume later)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pth")
    p.add_argument("--init", type=Path, default=None,
                   help="start from these weights (a checkpoint or weights.pth) with a fresh optimizer "
                        "and schedule: a second phase, e.g. with more --iters")
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    cfg = preset(args.config) if args.config in PRESETS else GraftConfig.from_dict(json.loads(Path(args.config).read_text()))
    model = GraftStereo(cfg).to(device)
    optimizer, scheduler = build_optim(model, args.lr, args.wd, args.steps, args.pct_start)
    step, elapsed = 0, 0.0
    last = args.out / "last.pth"
    if args.init is not None and not (args.resume and last.exists()):
        data = torch.load(args.init, map_location=device, weights_only=True)
        model.load_state_dict(data["model"])
        print(f"initialised from {args.init} (step {data.get('step', '?')} of its run)", flush=True)
    if args.resume and last.exists():
        data = torch.load(last, map_location=device, weights_only=True)
        model.load_state_dict(data["model"])
        step, elapsed = training.restore_state(data, optimizer, scheduler, rng)
    n_params = sum(p.numel() for p in model.parameters())
    print(f"{args.config}: {n_params} parameters, device {device}, amp {args.amp}, "
          f"crop {args.crop}, batch {args.batch}, iters {args.iters}, steps {args.steps}", flush=True)

    sampler = Sampler(SimDataset(args.data), args.crop, rng)
    val_items = load_val(SimDataset(args.val), args.val_frames, seed=7) if args.val else []
    log = open(args.out / "log.jsonl", "a")

    def save(path: Path) -> None:
        training.save_state(save_checkpoint, model, path, optimizer, scheduler, step, elapsed, rng, args)

    def checkpoint(at_step: int, at_elapsed: float, final: bool = False) -> None:
        nonlocal step, elapsed
        step, elapsed = at_step, at_elapsed
        save(last)
        # weights only (small): what export.py reads
        save_checkpoint(model, str(args.out / "weights.pth"), step=step, elapsed_s=elapsed)
        if val_items:
            v = validate(model, val_items, args.iters, device)
            rec = {"step": step, "elapsed_s": round(elapsed, 1), "val": v, "final": final}
            log.write(json.dumps(rec) + "\n"); log.flush()
            print(f"[val] step {step}: " + " ".join(f"{k} {x:.3f}" for k, x in v.items()), flush=True)

    model.train()
    training.run(step=step, elapsed=elapsed, steps=args.steps,
                 next_batch=lambda: sampler.batch(args.batch, device),
                 train_step=lambda batch: train_step(model, optimizer, scheduler, batch, args.iters, args.amp, device),
                 lr=lambda: scheduler.get_last_lr()[0],
                 describe=lambda avg: f"loss {avg['loss']:.3f} epe {avg['epe']:.3f} bad1 {avg['bad1']:.1f}",
                 checkpoint=checkpoint, log=log, log_every=args.log_every,
                 ckpt_minutes=args.ckpt_minutes, stop_after_minutes=args.stop_after_minutes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
