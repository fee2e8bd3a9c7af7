#!/usr/bin/env python3
"""Fine-tune the full GRAFT-Stereo model (early + late fusion) from the late-fusion
model: encoder input RGB + XYZ (extra_channels=3), the new input channels zero-initialised
so training starts exactly at the late-fusion model.

    models/.venv/bin/python models/train_fusion.py --data out/train5/train --val out/train5/trainval \\
        --init models/full/base-checkpoint.pth --prefill out/prefill/run/weights.pth \\
        --out out/fusion/run --steps 600
    # continue (same --out, same --steps): ... --resume
    # then: models/.venv/bin/python models/export.py --checkpoint out/fusion/run/weights.pth --out models/full

Per sample (train.py's Sampler: crop, photometric jitter, sparse points: N uniform GT pixels,
N log-uniform 100..3000 per frame scaled to the crop, or 4/8/16 beams), one init mode:
  zero (p=0.2)     all-zero init and zero XYZ (the model must also work without LiDAR),
  ipbasic (p=0.4)  IP-Basic pre-filled disparity (graftd's default late fusion),
  neural (p=0.4)   the frozen neural pre-fill's depth (points kept) -> f*b/Z.
Every guided sample gets the XYZ channels (graft_models.fusion.xyz_maps, = the engine's
service/engine/src/fusion.rs): the input points plus the top-K confident pre-filled pixels
(paper §4.3: 1000 per frame; K scaled to the crop area).

Validation (--val, first 8 frames, 300 points, seed 7), EPE / Bad1 at --iters iterations:
  late_*  IP-Basic init, zero XYZ  (what the late-fusion model is evaluated on),
  full_*  neural init + XYZ        (GRAFT-Stereo, full fusion),
  zero_*  zero init, zero XYZ.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


from graft_models import recipe
from graft_models.data import MAX_DISP, SimDataset, prefill_disparity, uniform_sparse
from graft_models import training
from graft_models import ipbasic
from graft_models import prefill_net
from graft_models.fusion import fused_inputs, widen_input
from graft_models.geometry import InputPadder
from graft_models.fine import load_any
from graft_models.model import GraftStereo

MODE_P = (("zero", 0.2), ("ipbasic", 0.4), ("neural", 0.4))
EXTRA_CHANNELS = 3


def disparity_to_depth(disp: np.ndarray, fb: float) -> np.ndarray:
    return np.where(disp > 0, np.float32(fb) / np.maximum(disp, 1e-6), 0).astype(np.float32)


class FusionSampler(recipe.Sampler):
    """recipe.Sampler's crop and sparse points, with this script's init modes and XYZ."""

    def __init__(self, ds: SimDataset, crop, rng, prefill: prefill_net.PrefillNet, augment: bool = True):
        super().__init__(ds, crop, rng, augment)
        self.prefill = prefill

    def sample(self) -> dict:
        rng = self.rng
        fid, left, right, gt, (y0, x0), sl = self.draw_crop()
        gt_c = gt[sl]
        u, acc, mode = rng.uniform(), 0.0, MODE_P[-1][0]
        for name, p in MODE_P:
            acc += p
            if u < acc:
                mode = name
                break
        l_c, r_c = left[sl], right[sl]
        if self.augment:
            l_c, r_c = recipe.photometric(l_c, rng), recipe.photometric(r_c, rng)
        ch, cw = gt_c.shape
        lxyz = np.zeros((EXTRA_CHANNELS, ch, cw), np.float32)
        rxyz = np.zeros_like(lxyz)
        init = np.zeros_like(gt_c)
        if mode != "zero":
            fb = self.ds.focal_baseline(fid)
            sparse = self.draw_sparse(fid, gt, sl)
            sdepth = disparity_to_depth(sparse, fb)
            if (sdepth > ipbasic.VALID_THRESHOLD).any():
                p2, p3 = self.ds.projections(fid)
                # the pre-fill sees the image the stereo network sees (jittered)
                lxyz, rxyz, depth, _ = fused_inputs(self.prefill, l_c, sdepth, p2, p3, x0, y0, gt.shape, fb)
                init = (prefill_disparity(sparse, fb) if mode == "ipbasic"
                        else ipbasic.depth_to_disparity(depth, fb))
        return {
            "left": np.ascontiguousarray(l_c.transpose(2, 0, 1), np.float32),
            "right": np.ascontiguousarray(r_c.transpose(2, 0, 1), np.float32),
            "gt": gt_c[None].astype(np.float32),
            "init": init[None].astype(np.float32),
            "left_xyz": lxyz, "right_xyz": rxyz,
            "mode": mode,
        }

    def batch(self, n: int, device: torch.device) -> dict:
        samples = [self.sample() for _ in range(n)]
        out = {k: torch.from_numpy(np.stack([s[k] for s in samples])).to(device)
               for k in ("left", "right", "gt", "init", "left_xyz", "right_xyz")}
        out["modes"] = [s["mode"] for s in samples]
        return out


# ---------------------------------------------------------------------------------------
def load_val(ds: SimDataset, frames: int, prefill: prefill_net.PrefillNet, seed: int = 7) -> list[dict]:
    """recipe.load_val's frames and points (same seed: same 300 points), plus the full
    model's inputs (neural init + XYZ), computed once: the pre-fill is frozen."""
    rng = np.random.default_rng(seed)
    items = []
    for fid in ds.ids[:frames]:
        gt = ds.disparity(fid)
        sparse = uniform_sparse(gt, 300, rng)
        fb = ds.focal_baseline(fid)
        left = ds.left(fid).astype(np.float32)
        p2, p3 = ds.projections(fid)
        zeros = np.zeros((EXTRA_CHANNELS,) + gt.shape, np.float32)
        lxyz, rxyz, depth, _ = fused_inputs(prefill, left, disparity_to_depth(sparse, fb), p2, p3, 0, 0, gt.shape, fb)
        items.append({
            "left": left, "right": ds.right(fid).astype(np.float32), "gt": gt,
            "runs": {"late": (prefill_disparity(sparse, fb), zeros, zeros),
                     "full": (ipbasic.depth_to_disparity(depth, fb), lxyz, rxyz),
                     "zero": (np.zeros_like(gt), zeros, zeros)},
        })
    return items


@torch.no_grad()
def validate(model: GraftStereo, items: list[dict], iters: int, device: torch.device) -> dict:
    was_training = model.training
    model.eval()
    res: dict[str, list[float]] = {}
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
    for it in items:
        h, w = it["gt"].shape
        padder = InputPadder(h, w, model.cfg.pad_multiple)
        left, right = padder.pad(t(it["left"].transpose(2, 0, 1))[None], t(it["right"].transpose(2, 0, 1))[None])
        gt = t(it["gt"])
        valid = (gt > 0) & (gt < MAX_DISP)
        for name, (init, lxyz, rxyz) in it["runs"].items():
            (init_p,) = padder.pad(t(init)[None, None])
            # XYZ is padded with zeros, not replicated (CONTRACT.md, "Early fusion")
            lx, rx = (torch.nn.functional.pad(t(x)[None], padder.pads) for x in (lxyz, rxyz))
            pred = model(left, right, init_p, iters=iters, left_xyz=lx, right_xyz=rx, test_mode=True)[-1]
            err = (padder.unpad(pred)[0, 0] - gt).abs()[valid]
            res.setdefault(f"{name}_epe", []).append(err.mean().item())
            res.setdefault(f"{name}_bad1", []).append((err > 1).float().mean().item() * 100)
    model.train(was_training)
    return {k: float(np.mean(v)) for k, v in res.items()}


# ---------------------------------------------------------------------------------------
def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="graft-sim training folder")
    p.add_argument("--val", type=Path, help="graft-sim validation folder (own seed; not the held-out test set)")
    p.add_argument("--val-frames", type=int, default=8)
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints + log.jsonl")
    p.add_argument("--init", type=Path, default=Path("models/full/base-checkpoint.pth"),
                   help="the late-fusion checkpoint to widen (RGB -> RGB + XYZ)")
    p.add_argument("--prefill", type=Path, required=True, help="the neural pre-fill checkpoint (frozen)")
    p.add_argument("--steps", type=int, default=600, help="total steps (fixes the one-cycle schedule)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--crop", type=recipe.parse_size, default=(256, 640), help="HxW at frame resolution")
    p.add_argument("--iters", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-4, help="fine-tune: 4x below train.py's")
    p.add_argument("--wd", type=float, default=1e-5)
    p.add_argument("--pct-start", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=4321)
    p.add_argument("--amp", choices=("bf16", "none"), default="none")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--ckpt-minutes", type=float, default=5.0, help="checkpoint + validation interval")
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--stop-after-minutes", type=float, default=None,
                   help="save and exit after this much wall time in this invocation (resume later)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pth")
    p.add_argument("--no-initial-val", action="store_true", help="skip the validation at step 0")
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    prefill = prefill_net.load_checkpoint(str(args.prefill)).to(device).eval()
    for q in prefill.parameters():
        q.requires_grad_(False)
    last = args.out / "last.pth"
    resuming = args.resume and last.exists()
    if resuming:
        model = load_any(str(last)).to(device)
    else:
        late = load_any(str(args.init))
        if late.cfg.extra_channels:
            raise SystemExit(f"{args.init} already has extra channels")
        model = widen_input(late, EXTRA_CHANNELS).to(device)
        print(f"widened {args.init} to RGB+XYZ (new input channels zero)", flush=True)
    optimizer, scheduler = training.build_optim(model, args.lr, args.wd, args.steps, args.pct_start)
    step, elapsed = 0, 0.0
    if resuming:
        data = torch.load(last, map_location=device, weights_only=True)
        step, elapsed = training.restore_state(data, optimizer, scheduler, rng)
    print(f"full model: {sum(q.numel() for q in model.parameters())} parameters, device {device}, "
          f"crop {args.crop}, batch {args.batch}, iters {args.iters}, steps {args.steps}, lr {args.lr}", flush=True)

    sampler = FusionSampler(SimDataset(args.data), args.crop, rng, prefill)
    val_items = load_val(SimDataset(args.val), args.val_frames, prefill) if args.val else []
    log = open(args.out / "log.jsonl", "a")

    def save(path: Path) -> None:
        training.save_state(type(model).save, model, path, optimizer, scheduler, step, elapsed, rng, args)

    def run_val(final: bool = False) -> None:
        if val_items:
            t0 = time.time()
            v = validate(model, val_items, args.iters, device)
            rec = {"step": step, "elapsed_s": round(elapsed, 1), "val": v, "final": final}
            log.write(json.dumps(rec) + "\n"); log.flush()
            print(f"[val] step {step} ({time.time() - t0:.0f}s): "
                  + " ".join(f"{k} {x:.3f}" for k, x in v.items()), flush=True)

    def checkpoint(at_step: int, at_elapsed: float, final: bool = False) -> None:
        nonlocal step, elapsed
        step, elapsed = at_step, at_elapsed
        save(last)
        model.save(str(args.out / "weights.pth"), step=step, elapsed_s=elapsed)  # export.py reads it
        run_val(final)

    if step == 0 and not args.no_initial_val:
        run_val()  # = the late-fusion model (XYZ weights are zero)
    model.train()
    training.run(step=step, elapsed=elapsed, steps=args.steps,
                 next_batch=lambda: sampler.batch(args.batch, device),
                 train_step=lambda batch: recipe.train_step(model, optimizer, scheduler, batch, args.iters, args.amp, device),
                 lr=lambda: scheduler.get_last_lr()[0],
                 describe=lambda avg: f"loss {avg['loss']:.3f} epe {avg['epe']:.3f} bad1 {avg['bad1']:.1f}",
                 checkpoint=checkpoint, log=log, log_every=args.log_every,
                 ckpt_minutes=args.ckpt_minutes, stop_after_minutes=args.stop_after_minutes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
