"""Early fusion: XYZ channels as service/engine/src/fusion.rs builds them, the widened
model's start, and the fine-tune's sampler / validation (tiny sizes)."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import train_fusion
from graft_models import graft_cpu
from graft_models.fusion import (
    back_project, neural_prefill, splat, top_k_for, top_k_pixels, widen_input, xyz_maps,
)
from graft_models.fine import FineStereo, candidates, load_any
from graft_models.model import GraftStereo, load_checkpoint
from graft_models.prefill_net import PrefillNet
from graft_models.random_init import random_model
from tolerance import GRAPH_ULPS, assert_close_in_ulps

F, CX, CY, FB = 700.0, 600.0, 170.0, 400.0
# A rig whose P2 and P3 differ only in the x translation: u_left - u_right = FB / Z exactly.
P2 = np.array([[F, 0, CX, 40.0], [0, F, CY, 0], [0, 0, 1, 0]])
P3 = np.array([[F, 0, CX, 40.0 - FB], [0, F, CY, 0], [0, 0, 1, 0]])
# KITTI's (graft-sim's) calib: P2 has a translation in every row.
K_P2 = np.array([[721.5377, 0, 609.5593, 44.85728], [0, 721.5377, 172.854, 0.2163791], [0, 0, 1, 0.002745884]])
K_P3 = np.array([[721.5377, 0, 609.5593, -339.5242], [0, 721.5377, 172.854, 2.199936], [0, 0, 1, 0.002729905]])


def _pixels(xyz):
    """{(row, col): (X, Y, Z)} of the written pixels."""
    rows, cols = np.nonzero(xyz[2])
    return {(int(r), int(c)): tuple(xyz[:, r, c]) for r, c in zip(rows, cols)}


def test_a_point_lands_a_disparity_apart_with_the_same_xyz():
    h, w, x0, y0 = 20, 80, 30, 5
    sparse = np.zeros((h, w), np.float32)
    sparse[7, 50] = 20.0  # disparity FB / 20 = 20 px
    zero = np.zeros_like(sparse)
    left, right = xyz_maps(sparse, sparse, zero, P2, P3, x0, y0, k=0)
    lp, rp = _pixels(left), _pixels(right)
    assert list(lp) == [(7, 50)] and list(rp) == [(7, 30)]
    assert lp[(7, 50)] == rp[(7, 30)]
    x, y, z = lp[(7, 50)]
    assert z == pytest.approx(20.0)
    assert x == pytest.approx((50 + x0 - CX) * 20 / F - 40 / F, rel=1e-5)
    # a point whose right projection leaves the crop is written on the left only
    sparse[7, 50], sparse[3, 10] = 0, 20.0
    left, right = xyz_maps(sparse, sparse, zero, P2, P3, x0, y0, k=0)
    assert list(_pixels(left)) == [(3, 10)] and not _pixels(right)


def test_the_nearer_point_wins_a_pixel():
    h, w = 12, 80
    sparse = np.zeros((h, w), np.float32)
    depth = np.full((h, w), 50.0, np.float32)
    conf = np.zeros_like(depth)
    # near (input point): col 50, Z 10 -> d 40 -> right col 10; far (top-1): col 20, Z 40 -> d 10 -> col 10
    for near_is_input in (True, False):
        sparse[:], conf[:] = 0, 0
        (ni, fi) = ((4, 50), (4, 20)) if near_is_input else ((4, 20), (4, 50))
        zi, zt = (10.0, 40.0) if near_is_input else (40.0, 10.0)
        sparse[ni] = zi
        depth[fi], conf[fi] = zt, 0.9
        _, right = xyz_maps(sparse, depth, conf, P2, P3, 0, 0, k=1)
        assert _pixels(right)[(4, 10)][2] == pytest.approx(10.0)
    pts = np.array([[1.0, 0, 30], [2.0, 0, 20], [3.0, 0, 20], [4.0, 0, 25]])
    out = splat(pts, np.array([5, 5, 5, 5]), 2, 4)
    assert out[:, 1, 1].tolist() == [2.0, 0, 20]  # smallest Z; equal Z: the earlier point


def test_top_k_excludes_input_pixels_respects_k_and_breaks_ties_low():
    h, w = 6, 10
    depth = np.full((h, w), 15.0, np.float32)
    depth[0, :] = 0.05  # no valid depth: never chosen
    conf = np.full((h, w), 0.5, np.float32)
    conf[0, 3] = 0.99
    conf[2, 7] = 0.8
    conf[3, 1] = np.nan
    sparse = np.zeros((h, w), np.float32)
    sparse[1, 1] = sparse[5, 9] = 12.0
    conf[1, 1] = conf[5, 9] = 1.0  # keep_points: the input points are the most confident
    got = top_k_pixels(depth, conf, sparse, 4)
    # (2,7) first, then ties at 0.5 in index order, skipping row 0 and the input (1,1)
    assert got.tolist() == [2 * w + 7, 1 * w + 0, 1 * w + 2, 1 * w + 3]
    assert len(top_k_pixels(depth, conf, sparse, 1000)) == (h - 1) * w - 2 - 1
    assert len(top_k_pixels(depth, conf, sparse, 0)) == 0
    # through xyz_maps: the input points plus exactly K others
    left, _ = xyz_maps(sparse, depth, conf, K_P2, K_P3, 100, 50, k=4)
    assert set(_pixels(left)) == {(1, 1), (5, 9), (2, 7), (1, 0), (1, 2), (1, 3)}
    assert top_k_for((375, 1242), (375, 1242)) == 1000
    assert top_k_for((256, 640), (375, 1242)) == round(1000 * 256 * 640 / (375 * 1242)) == 352


def test_back_projection_round_trips_and_lands_on_its_own_pixel():
    rng = np.random.default_rng(0)
    h, w, x0, y0 = 30, 60, 400, 100
    depth = rng.uniform(3, 70, (h, w)).astype(np.float32)
    conf = rng.uniform(0, 1, (h, w)).astype(np.float32)
    sparse = np.zeros_like(depth)
    k = 200
    left, right = xyz_maps(sparse, depth, conf, K_P2, K_P3, x0, y0, k)
    chosen = top_k_pixels(depth, conf, sparse, k)
    got = _pixels(left)
    assert set(got) == {(int(i // w), int(i % w)) for i in chosen}
    for (r, c), xyz in got.items():
        p = K_P2 @ np.array([*xyz, 1.0])
        assert p[2] == pytest.approx(depth[r, c], rel=1e-5)
        assert p[0] / p[2] == pytest.approx(c + x0, abs=1e-3) and p[1] / p[2] == pytest.approx(r + y0, abs=1e-3)
    X = back_project(K_P2, np.array([123.0]), np.array([45.0]), np.array([17.0]))[0]
    assert K_P2 @ np.append(X, 1) == pytest.approx([123 * 17, 45 * 17, 17])
    assert len(_pixels(right)) > 0.5 * k  # most stay inside the crop on the right


def test_neural_prefill_keeps_points_and_handles_unpadded_crops():
    torch.manual_seed(0)
    model = PrefillNet().train()
    image = np.random.default_rng(1).uniform(0, 255, (40, 70, 3)).astype(np.float32)
    sparse = np.zeros((40, 70), np.float32)
    sparse[10, 20], sparse[33, 61] = 7.5, 31.0
    depth, conf = neural_prefill(model, image, sparse, FB)
    assert model.training  # restored
    assert depth.shape == conf.shape == (40, 70)
    assert depth[10, 20] == 7.5 and conf[10, 20] == 1.0 and depth[33, 61] == 31.0
    assert depth.min() >= FB / 256 - 1e-5 and depth.max() <= 80.0 + 1e-4


# The late-fusion model models/full was fine-tuned from (the default before its census term).
BASE_CKPT = Path(__file__).resolve().parents[1] / "full" / "base-checkpoint.pth"


@pytest.mark.parametrize("source", ["random", "base", "census2"])
def test_widened_model_starts_at_the_late_fusion_model(source):
    if source == "base":
        late = load_checkpoint(str(BASE_CKPT))
    elif source == "census2":  # the default model's kind: the fine term must survive widening
        late = random_model(candidates()["census2"], 0).eval()
    else:
        late = random_model(graft_cpu(), 0).eval()
    fused = widen_input(late).eval()
    assert type(fused) is type(late)
    assert fused.cfg == late.cfg.replace(extra_channels=3)
    if source == "census2":
        assert fused.fcfg.fine == late.fcfg.fine
    w = fused.cnet.conv1.weight
    assert torch.equal(w[:, :3], late.cnet.conv1.weight) and not w[:, 3:].any()
    g = torch.Generator().manual_seed(0)
    left = torch.rand(1, 3, 64, 128, generator=g) * 255
    right = torch.rand(1, 3, 64, 128, generator=g) * 255
    init = torch.rand(1, 1, 64, 128, generator=g) * 8
    xyz = torch.zeros(1, 3, 64, 128)
    xyz[..., ::3, ::4] = torch.randn(xyz[..., ::3, ::4].shape, generator=g) * 10 + 20
    with torch.no_grad():
        ref = late(left, right, init, iters=3)
        got = fused(left, right, init, iters=3, left_xyz=xyz, right_xyz=torch.roll(xyz, -8, 3))
        zero = fused(left, right, init, iters=3, left_xyz=xyz * 0, right_xyz=xyz * 0)
    for a, b, c in zip(ref, got, zero):
        # the widened convolution may take another kernel path: equal up to rounding
        assert_close_in_ulps(b, a, GRAPH_ULPS, "xyz")
        assert_close_in_ulps(c, a, GRAPH_ULPS, "zero xyz")


def _tiny_dataset(root, h=80, w=240):
    rng = np.random.default_rng(0)
    for d in ("image_2", "image_3", "disp_occ_0", "calib"):
        (root / d).mkdir(parents=True)
    right = cv2.GaussianBlur(rng.integers(0, 256, (h, w + 16, 3), dtype=np.uint8), (3, 3), 0)
    left = np.roll(right, 8, axis=1)
    disp = np.full((h, w), 8.0, np.float32)
    disp[:, :8] = 0
    cv2.imwrite(str(root / "image_2" / "000000.png"), cv2.cvtColor(left[:, :w], cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(root / "image_3" / "000000.png"), cv2.cvtColor(right[:, :w], cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(root / "disp_occ_0" / "000000.png"), (disp * 256).astype(np.uint16))
    fmt = lambda m: " ".join(f"{v:.6e}" for v in m.ravel())  # noqa: E731
    (root / "calib" / "000000.txt").write_text(f"P2: {fmt(K_P2)}\nP3: {fmt(K_P3)}\n")
    return train_fusion.SimDataset(root)


def test_fusion_sampler_train_step_and_validation(tmp_path):
    ds = _tiny_dataset(tmp_path)
    prefill = PrefillNet().eval()
    sampler = train_fusion.FusionSampler(ds, (64, 128), np.random.default_rng(0), prefill)
    modes = set()
    for _ in range(12):
        s = sampler.sample()
        modes.add(s["mode"])
        assert s["left_xyz"].shape == s["right_xyz"].shape == (3, 64, 128)
        if s["mode"] == "zero":
            assert not s["left_xyz"].any() and not s["init"].any()
        else:
            assert s["left_xyz"][2].any() and (s["init"] > 0).all()
    assert modes == {"zero", "ipbasic", "neural"}
    model = widen_input(random_model(graft_cpu(), 0)).train()
    opt, sched = train_fusion.training.build_optim(model, 1e-4, 1e-5, 10, 0.1)
    guided = next(x for x in iter(sampler.sample, None) if x["mode"] != "zero")
    batch = {k: torch.from_numpy(guided[k][None]) for k in ("left", "right", "gt", "init", "left_xyz", "right_xyz")}
    m = train_fusion.recipe.train_step(model, opt, sched, batch, 1, "none", torch.device("cpu"))
    assert np.isfinite(m["loss"])
    assert model.cnet.conv1.weight[:, 3:].abs().sum() > 0  # the XYZ inputs learn
    v = train_fusion.validate(model, train_fusion.load_val(ds, 1, prefill), 1, torch.device("cpu"))
    assert set(v) == {f"{r}_{k}" for r in ("late", "full", "zero") for k in ("epe", "bad1")}


@pytest.mark.parametrize("kind", ["graft-cpu", "census2"])
def test_a_widened_model_saves_and_loads_as_its_own_kind(tmp_path, kind):
    late = random_model(candidates()["census2"] if kind == "census2" else graft_cpu(), 0).eval()
    fused = widen_input(late).eval()
    path = tmp_path / "w.pth"
    fused.save(str(path), step=3)
    back = load_any(str(path))
    assert type(back) is (FineStereo if kind == "census2" else GraftStereo)
    assert back.cfg.extra_channels == 3
    for (k, a), (k2, b) in zip(fused.state_dict().items(), back.state_dict().items()):
        assert k == k2 and torch.equal(a, b), k
