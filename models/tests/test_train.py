"""Fast checks of the training code (graft_models.recipe and .data, evaluate.py's metrics)."""

import math

import numpy as np
import pytest
import torch

import evaluate
from graft_models import data as graft_data
from graft_models import recipe
from graft_models.training import build_optim
from graft_models.config import preset
from graft_models.model import GraftStereo


def test_sequence_weights_match_raft_stereo():
    w = recipe.sequence_weights(8, 0.9)
    g = 0.9 ** (15 / 7)
    assert len(w) == 8 and w[-1] == 1.0
    assert w == pytest.approx([g ** (7 - i) for i in range(8)])
    assert w[0] == pytest.approx(0.9 ** 15)  # the span does not depend on the iteration count
    assert recipe.sequence_weights(16, 0.9)[0] == pytest.approx(0.9 ** 15)
    assert recipe.sequence_weights(1) == [1.0]


def test_sequence_loss_uses_valid_pixels_only():
    gt = torch.full((1, 1, 4, 4), 10.0)
    valid = torch.zeros_like(gt, dtype=torch.bool)
    valid[..., :2, :] = True
    pred = gt.clone()
    pred[..., 2:, :] = 1000.0  # invalid pixels: ignored
    preds = [pred + 2.0, pred + 1.0]
    loss, m = recipe.sequence_loss(preds, gt, valid)
    w = recipe.sequence_weights(2)
    assert loss.item() == pytest.approx(w[0] * 2 + w[1] * 1)
    assert m["epe"] == pytest.approx(1.0)


def test_settle_prices_the_late_iterations_moves_only():
    gt = torch.full((1, 1, 2, 2), 10.0)
    valid = torch.ones_like(gt, dtype=torch.bool)
    # four iterations: moves of 4, 2, 1 px; the second half is iterations 2 and 3
    preds = [gt + 7.0, gt + 3.0, gt + 1.0, gt + 0.0]
    plain, _ = recipe.sequence_loss(preds, gt, valid)
    settled, m = recipe.sequence_loss(preds, gt, valid, settle=0.5)
    w = recipe.sequence_weights(4)
    assert settled.item() == pytest.approx(plain.item() + 0.5 * (w[2] * 2.0 + w[3] * 1.0))
    assert m["late_move"] == pytest.approx(1.5)
    assert "late_move" not in recipe.sequence_loss(preds, gt, valid)[1]


def _tiny_batch(seed=0, h=64, w=128, d=6.0):
    g = torch.Generator().manual_seed(seed)
    right = torch.rand(2, 3, h, w + 16, generator=g) * 255
    right = torch.nn.functional.avg_pool2d(right, 3, 1, 1)  # some texture scale
    left = torch.roll(right, shifts=int(d), dims=3)  # left x matches right x - d
    right, left = right[..., :w], left[..., :w]
    gt = torch.full((2, 1, h, w), d)
    gt[..., :, : int(d)] = 0  # no match at the left border
    return {"left": left.contiguous(), "right": right.contiguous(), "gt": gt, "init": gt * 0.5}


def test_training_steps_reduce_loss():
    torch.manual_seed(0)
    model = GraftStereo(preset("graft-cpu")).train()
    opt, sched = build_optim(model, 2e-3, 1e-5, 30, 0.1)
    batch = _tiny_batch()
    dev = torch.device("cpu")
    losses = [recipe.train_step(model, opt, sched, batch, 3, "none", dev)["loss"] for _ in range(12)]
    assert all(math.isfinite(x) for x in losses)
    assert np.mean(losses[-3:]) < np.mean(losses[:3])


def test_sampler_and_guidance(tmp_path):
    rng = np.random.default_rng(0)
    gt = np.zeros((40, 60), np.float32)
    gt[10:, :] = rng.uniform(5, 50, size=(30, 60)).astype(np.float32)
    sparse = graft_data.uniform_sparse(gt, 25, rng)
    assert (sparse > 0).sum() == 25 and np.all(sparse[sparse > 0] == gt[sparse > 0])
    assert recipe.make_guidance(gt, "zero", 380.0, None).max() == 0
    assert np.array_equal(recipe.make_guidance(gt, "naive", 380.0, sparse), sparse)
    filled = recipe.make_guidance(gt, "ipbasic", 380.0, sparse)
    assert (filled > 0).all()  # fast_nearest is dense
    # IP-Basic only spreads (and smooths) the given values: none leaves their range
    lo, hi = sparse[sparse > 0].min(), sparse.max()
    assert filled.min() >= lo * (1 - 1e-4) and filled.max() <= hi * (1 + 1e-4)


def test_photometric_stays_in_range():
    img = np.random.default_rng(1).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    out = recipe.photometric(img, np.random.default_rng(2))
    assert out.dtype == np.float32 and out.min() >= 0 and out.max() <= 255


def test_metrics():
    gt = np.array([[10.0, 20.0, 0.0, 300.0]], np.float32)
    pred = np.array([[10.5, 23.0, 5.0, 1.0]], np.float32)
    m = evaluate.metrics(pred, gt, fb=400.0)  # only the first two pixels are valid
    assert m["epe"] == pytest.approx(1.75)
    assert m["bad1"] == pytest.approx(50.0) and m["bad2"] == pytest.approx(50.0)
    z = np.array([400 / 10.5 - 40, 400 / 23 - 20]) * 1000  # both true depths <= 80 m
    assert m["mae_mm"] == pytest.approx(np.abs(z).mean(), rel=1e-5)
