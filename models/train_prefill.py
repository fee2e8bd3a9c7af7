#!/usr/bin/env python3
"""Train PrefillNet (the neural depth pre-fill) on graft-sim frames: left image +
sparse depth -> dense depth + confidence, Laplace NLL (+ L1), AdamW + one-cycle.

    models/.venv/bin/python models/train_prefill.py --data out/train5/train \\
        --val out/train5/trainval --out out/prefill/run --steps 3000
    # continue an interrupted run (same --out, same --steps):
    models/.venv/bin/python models/train_prefill.py ... --resume
    # then: models/.venv/bin/python models/export_prefill.py --checkpoint out/prefill/run/weights.pth --out models/prefill

Per sample: a random crop (multiples of 32), a random horizontal flip (monocular: no
stereo geometry to break), train.py's photometric jitter, and sparse input points: N
ground-truth depth pixels drawn uniformly (N log-uniform in 100..3000 per frame, the crop
gets its share, as train.py does), or (p=0.2) the projected points of 4/8/16 LiDAR beams
(`sparse_beams_*`, disparity -> depth f*b/d). Target: the ground-truth depth (`depth/`,
uint16 m x 256, 0 = invalid) where valid and <= 80 m; pixels without a target (sky, > 80 m)
are trained towards low confidence (prefill_net.prefill_loss).

Validation (`--val`, first 8 frames, 300 points drawn with seed 7, frames padded to 32):
depth MAE / RMSE (mm, valid GT <= 80 m) of the net (input points re-inserted, as the caller
does) and of IP-Basic (`ipbasic.prefill`, graftd's default method) on the same points, and
the MAE of the net's 1000 most confident pixels among those that are not input points
(what early fusion consumes; paper §4.3), with the share of them that has ground truth.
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


from graft_models.data import SimDataset, read_disp_png, uniform_sparse
from graft_models import training
from graft_models.training import build_optim
from graft_models import ipbasic
from graft_models.prefill_net import (
    PAD_MULTIPLE, VALID_THRESHOLD, PrefillConfig, PrefillNet, keep_points, param_count, prefill_loss,
    save_checkpoint)
from graft_models.recipe import BEAM_SETTINGS, N_POINTS_RANGE, parse_size, photometric

MAX_TARGET_DEPTH = 80.0  # metres: the supervised range
BEAMS_P = 0.2
TOP_K = 1000


def read_depth(ds: SimDataset, fid: str) -> np.ndarray:
    """Ground-truth depth in metres, 0 = invalid (same uint16 x 256 PNG as disparity)."""
    return read_disp_png(ds.root / "depth" / f"{fid}.png")


class DepthSampler:
    def __init__(self, ds: SimDataset, crop: tuple[int, int], rng: np.random.Generator, augment: bool = True):
        self.ds, self.crop, self.rng, self.augment = ds, crop, rng, augment
        self.beams = [s for s in BEAM_SETTINGS if ds.has_setting(s)]

    def sample(self) -> dict[str, np.ndarray]:
        rng = self.rng
        fid = self.ds.ids[rng.integers(len(self.ds))]
        img, gt = self.ds.left(fid), read_depth(self.ds, fid)
        h, w = gt.shape
        ch, cw = self.crop
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        sl = (slice(y0, y0 + ch), slice(x0, x0 + cw))
        gt_c = gt[sl]
        if self.beams and rng.uniform() < BEAMS_P:
            disp = self.ds.sparse(fid, self.beams[rng.integers(len(self.beams))])[sl]
            sparse = np.where(disp > 0, np.float32(self.ds.focal_baseline(fid)) / np.maximum(disp, 1e-6), 0)
        else:
            n_frame = math.exp(rng.uniform(math.log(N_POINTS_RANGE[0]), math.log(N_POINTS_RANGE[1])))
            frac = (gt_c > 0).sum() / max(1, (gt > 0).sum())
            sparse = uniform_sparse(gt_c, int(rng.binomial(int(round(n_frame)), min(1.0, frac))), rng)
        img_c = img[sl]
        if self.augment:
            img_c = photometric(img_c, rng)
            if rng.uniform() < 0.5:
                img_c, gt_c, sparse = img_c[:, ::-1], gt_c[:, ::-1], sparse[:, ::-1]
        return {"image": np.ascontiguousarray(img_c.transpose(2, 0, 1), np.float32),
                "sparse": np.ascontiguousarray(sparse[None], np.float32),
                "gt": np.ascontiguousarray(gt_c[None], np.float32)}

    def batch(self, n: int, device: torch.device) -> dict[str, torch.Tensor]:
        samples = [self.sample() for _ in range(n)]
        return {k: torch.from_numpy(np.stack([s[k] for s in samples])).to(device) for k in samples[0]}


def target_valid(gt: torch.Tensor) -> torch.Tensor:
    return (gt > VALID_THRESHOLD) & (gt <= MAX_TARGET_DEPTH)


def train_step(model, optimizer, scheduler, batch, l1_weight: float, clip: float = 1.0) -> dict:
    depth, conf = model(batch["image"], batch["sparse"])
    valid = target_valid(batch["gt"])
    loss = prefill_loss(depth, conf, batch["gt"], MAX_TARGET_DEPTH, l1_weight)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    with torch.no_grad():
        mae = (depth - batch["gt"]).abs()[valid].mean().item()
    return {"loss": loss.item(), "mae_m": mae}


# ---------------------------------------------------------------------------------------
def pad_frame(image: np.ndarray, sparse: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, tuple]:
    """HxWx3 image, HxW sparse -> padded tensors (image replicate, sparse zeros), pads."""
    h, w = sparse.shape
    ph, pw = (-h) % PAD_MULTIPLE, (-w) % PAD_MULTIPLE
    pads = (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2)
    img = F.pad(torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))[None].float(), pads, mode="replicate")
    sp = F.pad(torch.from_numpy(sparse)[None, None].float(), pads)
    return img, sp, pads


def load_val(ds: SimDataset, frames: int, seed: int = 7, points: int = 300) -> list[dict]:
    rng = np.random.default_rng(seed)
    items = []
    for fid in ds.ids[:frames]:
        gt = read_depth(ds, fid)
        sparse = uniform_sparse(gt, points, rng)
        items.append({"image": ds.left(fid).astype(np.float32), "gt": gt, "sparse": sparse,
                      "ipbasic": ipbasic.prefill(sparse)})
    return items


@torch.no_grad()
def predict(model: PrefillNet, image: np.ndarray, sparse: np.ndarray, device) -> tuple[np.ndarray, np.ndarray]:
    """Frame-resolution depth and confidence, input points re-inserted (as the caller does)."""
    img, sp, (l, r, t, b) = pad_frame(image, sparse)
    sp = sp.to(device)
    depth, conf = keep_points(*model(img.to(device), sp), sp)
    h, w = depth.shape[-2:]
    crop = lambda x: x[0, 0, t:h - b, l:w - r].cpu().numpy()  # noqa: E731
    return crop(depth), crop(conf)


def validate(model: PrefillNet, items: list[dict], device) -> dict:
    was_training = model.training
    model.eval()
    res: dict[str, list[float]] = {}
    for it in items:
        depth, conf = predict(model, it["image"], it["sparse"], device)
        gt = it["gt"]
        valid = (gt > VALID_THRESHOLD) & (gt <= MAX_TARGET_DEPTH)
        for name, pred in (("net", depth), ("ipbasic", it["ipbasic"])):
            err = np.abs(pred - gt)[valid]
            res.setdefault(f"{name}_mae_mm", []).append(float(err.mean() * 1e3))
            res.setdefault(f"{name}_rmse_mm", []).append(float(np.sqrt((err ** 2).mean()) * 1e3))
        # top-K confident pixels that are not input points (the input points are LiDAR anyway)
        cand = np.flatnonzero(~(it["sparse"] > VALID_THRESHOLD).ravel())
        top = cand[np.argsort(-conf.ravel()[cand], kind="stable")[:TOP_K]]
        has_gt = valid.ravel()[top]
        err_top = np.abs(depth.ravel()[top] - gt.ravel()[top])[has_gt]
        res.setdefault("net_top1000_mae_mm", []).append(float(err_top.mean() * 1e3) if has_gt.any() else float("nan"))
        res.setdefault("net_top1000_gt_frac", []).append(float(has_gt.mean()))
    model.train(was_training)
    return {k: float(np.nanmean(v)) for k, v in res.items()}


# ---------------------------------------------------------------------------------------
def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="graft-sim training folder (needs depth/)")
    p.add_argument("--val", type=Path, help="graft-sim validation folder")
    p.add_argument("--val-frames", type=int, default=8)
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints + log.jsonl")
    p.add_argument("--channels", default="8,16,32,48", help="U-Net widths at 1/4, 1/8, 1/16, 1/32")
    p.add_argument("--prop-steps", type=int, default=2, help="NLSPN-style propagation steps (0 = none)")
    p.add_argument("--steps", type=int, default=3000, help="total steps (fixes the one-cycle schedule)")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--crop", type=parse_size, default=(256, 640), help="HxW, multiples of 32")
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--wd", type=float, default=1e-4)
    p.add_argument("--pct-start", type=float, default=0.05)
    p.add_argument("--l1-weight", type=float, default=1.0, help="weight of the plain L1 (metres) term")
    p.add_argument("--seed", type=int, default=1234)
    p.add_argument("--threads", type=int, default=2,
                   help="torch threads; use 1 while another heavy process runs on a 2-core box "
                        "(measured: 2 threads there were 8x slower per step, OpenMP oversubscription)")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--ckpt-minutes", type=float, default=3.0)
    p.add_argument("--log-every", type=int, default=20)
    p.add_argument("--stop-after-minutes", type=float, default=None,
                   help="save and exit after this much wall time in this invocation (resume later)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pth")
    args = p.parse_args()
    if args.crop[0] % PAD_MULTIPLE or args.crop[1] % PAD_MULTIPLE:
        p.error(f"--crop must be multiples of {PAD_MULTIPLE}")

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    cfg = PrefillConfig(tuple(int(c) for c in args.channels.split(",")), args.prop_steps)
    model = PrefillNet(cfg).to(device)
    optimizer, scheduler = build_optim(model, args.lr, args.wd, args.steps, args.pct_start)
    step, elapsed = 0, 0.0
    last = args.out / "last.pth"
    if args.resume and last.exists():
        data = torch.load(last, map_location=device, weights_only=True)
        model.load_state_dict(data["model"])
        step, elapsed = training.restore_state(data, optimizer, scheduler, rng)
    print(f"PrefillNet {cfg.to_dict()}: {param_count(model)} parameters, device {device}, crop {args.crop}, "
          f"batch {args.batch}, steps {args.steps}", flush=True)

    sampler = DepthSampler(SimDataset(args.data), args.crop, rng)
    val_items = load_val(SimDataset(args.val), args.val_frames) if args.val else []
    log = open(args.out / "log.jsonl", "a")

    def checkpoint(at_step: int, at_elapsed: float, final: bool = False) -> None:
        nonlocal step, elapsed
        step, elapsed = at_step, at_elapsed
        training.save_state(save_checkpoint, model, last, optimizer, scheduler, step, elapsed, rng, args)
        save_checkpoint(model, str(args.out / "weights.pth"), step=step, elapsed_s=elapsed)  # export_prefill reads it
        if val_items:
            v = validate(model, val_items, device)
            log.write(json.dumps({"step": step, "elapsed_s": round(elapsed, 1), "val": v, "final": final}) + "\n")
            log.flush()
            print(f"[val] step {step}: " + " ".join(f"{k} {x:.1f}" if "mm" in k else f"{k} {x:.3f}"
                                                    for k, x in v.items()), flush=True)

    model.train()
    training.run(step=step, elapsed=elapsed, steps=args.steps,
                 next_batch=lambda: sampler.batch(args.batch, device),
                 train_step=lambda batch: train_step(model, optimizer, scheduler, batch, args.l1_weight),
                 lr=lambda: scheduler.get_last_lr()[0],
                 describe=lambda avg: f"loss {avg['loss']:.3f} mae {avg['mae_m']:.3f} m",
                 checkpoint=checkpoint, log=log, log_every=args.log_every,
                 ckpt_minutes=args.ckpt_minutes, stop_after_minutes=args.stop_after_minutes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
