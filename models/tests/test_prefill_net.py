"""Fast checks of the neural depth pre-fill (graft_models/prefill_net.py, train_prefill.py,
export_prefill.py)."""

import json
import math

import numpy as np
import pytest
import torch

import export_prefill
import train_prefill
from graft_models.prefill_net import (
    B0, NO_TARGET_ERROR, PrefillConfig, PrefillNet, keep_points, laplace_nll, prefill_loss, pyramid_guess)


def _batch(seed=0, b=2, h=64, w=128, points=60):
    """A textured image whose depth follows the rows (a ground plane) and the sparse points."""
    g = torch.Generator().manual_seed(seed)
    image = torch.nn.functional.avg_pool2d(torch.rand(b, 3, h, w, generator=g) * 255, 5, 1, 2)
    rows = torch.arange(h, dtype=torch.float32).view(1, 1, h, 1)
    gt = (60.0 / (1.0 + rows / 8.0)).expand(b, 1, h, w).clone()  # 60 m at the top .. ~7 m at the bottom
    gt[:, :, :4] = 0  # "sky": no ground truth
    sparse = torch.zeros_like(gt)
    for i in range(b):
        idx = torch.randperm(h * w, generator=g)[:points]
        sparse[i].view(-1)[idx] = gt[i].view(-1)[idx]
    return image, sparse, gt


def test_shapes_positive_and_in_range():
    torch.manual_seed(0)
    model = PrefillNet().eval()
    image, sparse, _ = _batch()
    with torch.no_grad():
        depth, conf = model(image, sparse)
    assert depth.shape == conf.shape == (2, 1, 64, 128)
    assert torch.isfinite(depth).all() and (depth > 0).all()
    assert (conf > 0).all() and (conf <= 1).all()
    # no points at all: still a finite, positive map
    with torch.no_grad():
        d0, c0 = model(image, torch.zeros_like(sparse))
    assert torch.isfinite(d0).all() and (d0 > 0).all() and torch.isfinite(c0).all()


def test_pyramid_guess_fills_and_keeps_known_cells():
    d = torch.zeros(1, 1, 8, 16)
    m = torch.zeros_like(d)
    d[0, 0, 1, 2], m[0, 0, 1, 2] = 10.0, 1.0
    d[0, 0, 6, 13], m[0, 0, 6, 13] = 30.0, 1.0
    g = pyramid_guess(d, m)
    assert (g > 0).all()
    assert g[0, 0, 1, 2] == 10.0 and g[0, 0, 6, 13] == 30.0
    assert g[0, 0, 0, 0] == 10.0 and g[0, 0, 7, 15] == 30.0  # each 8x8 cell takes its own point


def test_keep_points_reinserts_inputs():
    depth, conf = torch.full((1, 1, 4, 4), 5.0), torch.full((1, 1, 4, 4), 0.2)
    sparse = torch.zeros(1, 1, 4, 4)
    sparse[0, 0, 1, 1] = 7.0
    sparse[0, 0, 2, 2] = 0.05  # below the 0.1 m threshold: not a point
    d, c = keep_points(depth, conf, sparse)
    assert d[0, 0, 1, 1] == 7.0 and c[0, 0, 1, 1] == 1.0
    assert d[0, 0, 2, 2] == 5.0 and c[0, 0, 2, 2] == pytest.approx(0.2)


def test_loss_is_laplace_nll_on_valid_pixels_only():
    gt = torch.full((1, 1, 2, 2), 10.0)
    valid = torch.tensor([[[[True, True], [False, False]]]])
    depth = torch.tensor([[[[10.5, 9.0], [1000.0, -3.0]]]])  # invalid pixels: ignored
    conf = torch.tensor([[[[0.5, 0.1], [1e-9, 1.0]]]])
    expect = np.mean([0.5 / B0 * 0.5 - math.log(0.5), 1.0 / B0 * 0.1 - math.log(0.1)])
    assert laplace_nll(depth, conf, gt, valid).item() == pytest.approx(expect, rel=1e-6)
    assert laplace_nll(depth, conf, gt, valid, l1_weight=2.0).item() == pytest.approx(expect + 2.0 * 0.75, rel=1e-6)
    # the NLL is minimised where b = B0 / conf equals the error
    c = torch.linspace(0.01, 1, 200).view(1, 1, 1, -1)
    err = torch.full_like(c, 0.5)
    per = err / B0 * c - torch.log(c)
    assert c.view(-1)[per.argmin()].item() == pytest.approx(B0 / 0.5, abs=0.01)


def test_prefill_loss_pushes_no_target_pixels_to_low_confidence():
    gt = torch.tensor([[[[10.0, 0.0, 100.0]]]])  # valid, sky, beyond 80 m
    depth = torch.full_like(gt, 10.0)
    conf = torch.tensor([[[[1.0, 0.5, 0.5]]]], requires_grad=True)
    loss = prefill_loss(depth, conf, gt, 80.0)
    no_target = (NO_TARGET_ERROR / B0 * 0.5 - math.log(0.5))
    assert loss.item() == pytest.approx(1 / 3 * 0.0 + 2 / 3 * no_target, rel=1e-6)
    loss.backward()
    assert (conf.grad[0, 0, 1:] > 0).all()  # lower confidence there lowers the loss


def test_training_steps_reduce_loss():
    # one thread: on the busy 2-core CI box, 2 OpenMP threads made this 10x slower
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _train_a_few_steps()
    finally:
        torch.set_num_threads(threads)


def _train_a_few_steps():
    torch.manual_seed(0)
    model = PrefillNet(PrefillConfig()).train()
    opt, sched = train_prefill.build_optim(model, 3e-3, 1e-4, 40, 0.1)
    image, sparse, gt = _batch(b=2, w=96, points=40)
    batch = {"image": image, "sparse": sparse, "gt": gt}
    losses = [train_prefill.train_step(model, opt, sched, batch, 1.0)["loss"] for _ in range(12)]
    assert all(math.isfinite(x) for x in losses)
    assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:3])


def test_export_and_parity(tmp_path):
    torch.manual_seed(0)
    model = PrefillNet().eval()
    torch.nn.init.normal_(model.head.weight, std=0.05)  # exercise every branch of the head
    man = export_prefill.export(model, tmp_path, "test", parity_size=(64, 128))
    assert (tmp_path / "prefill.onnx").exists()
    on_disk = json.loads((tmp_path / "prefill.json").read_text())
    assert [t["name"] for t in on_disk["inputs"]] == ["image", "sparse_depth"]
    assert [t["name"] for t in on_disk["outputs"]] == ["depth", "confidence"]
    assert on_disk["inputs"][0]["shape"] == [1, 3, "H", "W"] and on_disk["pad_multiple"] == 32
    par = man["parity"]
    assert par["max_abs_diff_depth_m"] <= 1e-3 and par["max_abs_diff_confidence"] <= 1e-3
    # dynamic H, W: another size runs and matches too
    import onnx

    graph = onnx.load(str(tmp_path / "prefill.onnx")).graph
    assert [d.dim_param for d in graph.input[0].type.tensor_type.shape.dim[2:]] == ["H", "W"]
    from graft_models.onnx_export import make_session

    image, sparse = export_prefill.example_inputs(96, 64, points=40, seed=3)
    d_o, c_o = make_session(tmp_path / "prefill.onnx").run(None, {"image": image.numpy(), "sparse_depth": sparse.numpy()})
    with torch.no_grad():
        d_t, c_t = model(image, sparse)
    assert np.abs(d_o - d_t.numpy()).max() <= 1e-3 and np.abs(c_o - c_t.numpy()).max() <= 1e-3
