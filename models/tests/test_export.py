"""Export each configuration, check the graphs against the contract, and check that the
Python loop over the ONNX graphs reproduces the PyTorch forward pass."""

import collections
import json

import numpy as np
import onnx
import pytest

from conftest import EXPORT_CONFIGS as CONFIGS
from graft_models.onnx_export import GraphRunner, OPSET, graph_specs

# The official default model (11M parameters) is the longest export; early fusion is the
# CPU graph plus two inputs. Both run by default; CI may skip them with -m "not slow".
SLOW = {"raft-stereo", "graft-cpu-xyz"}


def params():
    return [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in CONFIGS]


@pytest.mark.parametrize("name", params())
def test_parity_over_8_iterations(name, exported):
    _, manifest = exported(name)
    assert manifest["parity"]["iterations"] == 8
    assert manifest["parity"]["max_abs_diff_px"] <= 1e-3


@pytest.mark.parametrize("name", params())
def test_graphs_follow_the_contract(name, exported):
    out, manifest = exported(name)
    assert json.loads((out / "model.json").read_text()) == manifest
    for graph, spec in manifest["graphs"].items():
        model = onnx.shape_inference.infer_shapes(onnx.load(out / spec["file"]))
        onnx.checker.check_model(model)
        assert {o.domain: o.version for o in model.opset_import}[""] == OPSET
        ops = collections.Counter(n.op_type for n in model.graph.node)
        assert "GridSample" not in ops
        values = list(model.graph.value_info) + list(model.graph.input) + list(model.graph.output)
        assert max(len(v.type.tensor_type.shape.dim) for v in values) <= 4, graph
        assert [i.name for i in model.graph.input] == [t["name"] for t in spec["inputs"]]
        assert [o.name for o in model.graph.output] == [t["name"] for t in spec["outputs"]]
        for value, t in zip(list(model.graph.input) + list(model.graph.output), spec["inputs"] + spec["outputs"]):
            dims = value.type.tensor_type.shape.dim
            assert len(dims) == len(t["shape"]), t["name"]
            for d, s in zip(dims, t["shape"]):
                if isinstance(s, int):
                    assert d.dim_value == s, t["name"]
                else:
                    assert d.dim_value == 0 and d.dim_param == s, f"{t['name']}: axis {s} must be dynamic"
    cfg = getattr(CONFIGS[name], "base", CONFIGS[name])  # a FineConfig wraps its GraftConfig
    if cfg.extra_channels:
        assert [t["name"] for t in manifest["graphs"]["encoder"]["inputs"]][2:] == ["left_xyz", "right_xyz"]
    fine = manifest["network"].get("fine", [])
    taps = next(t for t in manifest["graphs"]["update"]["inputs"] if t["role"] == "corr_taps")
    assert taps["shape"][1] == cfg.corr_channels + sum(t["channels"] for t in fine)
    if name == "census2":
        assert fine == [{"kind": "census", "stride": 2, "radius": 2, "window": 5, "cells": 8, "channels": 320}]


@pytest.mark.parametrize("name", ["graft-cpu", "raft-stereo-realtime"])
def test_shapes_follow_model_json_at_another_size(name, exported):
    """Dynamic H/W: run at a size the exporter never saw and check every output's shape
    against the symbolic shapes of model.json."""
    out, manifest = exported(name)
    cfg = CONFIGS[name]
    pm = cfg.pad_multiple
    h, w = 3 * pm, 5 * pm
    runner = GraphRunner(out)
    rng = np.random.default_rng(0)
    images = {t.name: (rng.random((1, t.shape[1], h, w)) * 255).astype(np.float32)
              for t in graph_specs(cfg)["encoder"]["inputs"]}
    enc = runner.encode(images)

    def resolve(shape):
        return [s if isinstance(s, int) else (h if s[0] == "H" else w) // (int(s.split("/")[1]) if "/" in s else 1)
                for s in shape]

    for t in manifest["graphs"]["encoder"]["outputs"]:
        assert list(enc[t["name"]].shape) == resolve(t["shape"]), t["name"]
    disp = np.full(resolve(manifest["graphs"]["update"]["inputs"][-1]["shape"]), 2.0, np.float32)
    results = runner.run(images, None, 2)
    assert list(results[-1].shape) == [1, 1, h, w]
    assert disp.shape[2:] == enc["hidden0"].shape[2:]


def test_an_encoder_fed_the_engines_pool_computes_what_the_graphs_own_pool_did(tmp_path):
    """export --downscale-by engine (the default): the encoder's image inputs are the 2 x 2
    pooled pair, model.json says so, and on a frame of camera bytes (integers: their means are
    exact) it gives the graph-pooling encoder's outputs; the other graphs are byte-identical."""
    from graft_models.onnx_export import GRAPH_FILES, export_graphs
    from graft_models.random_init import random_model

    model = random_model(CONFIGS["census2"], 0)
    old = export_graphs(model, tmp_path / "graph", name="g", source="s")
    new = export_graphs(model, tmp_path / "engine", name="g", source="s", downscale_by="engine")
    assert "downscale_by" not in old["input"] and new["input"]["downscale_by"] == "engine"
    shapes = {t["name"]: t["shape"] for t in new["graphs"]["encoder"]["inputs"]}
    assert shapes == {"left": [1, 3, "H/2", "W/2"], "right": [1, 3, "H/2", "W/2"]}
    for graph in ("update", "upsample", "mask"):
        assert (tmp_path / "graph" / GRAPH_FILES[graph]).read_bytes() == \
            (tmp_path / "engine" / GRAPH_FILES[graph]).read_bytes(), graph
    rng = np.random.default_rng(1)
    frame = {k: rng.integers(0, 256, (1, 3, 64, 256)).astype(np.float32) for k in ("left", "right")}
    ref, got = GraphRunner(tmp_path / "graph").encode(frame), GraphRunner(tmp_path / "engine").encode(frame)
    for name, r in ref.items():
        np.testing.assert_allclose(got[name], r, rtol=0, atol=1e-5 * max(float(np.abs(r).max()), 1.0), err_msg=name)


def test_max_iters_is_written_as_the_models_anytime_cap(tmp_path):
    """export --max-iters N: model.json's `anytime.max_iters` (graftd's default cap); without
    it no section (graftd then caps at 8), and a cap below 1 is refused before writing."""
    import export as export_script
    from graft_models import graft_cpu

    manifest = export_script.export(tmp_path / "capped", config=graft_cpu(), random_seed=0,
                                    parity_size=(64, 256), iters=2, max_iters=16)
    assert manifest["anytime"] == {"max_iters": 16}
    on_disk = json.loads((tmp_path / "capped" / "model.json").read_text())
    assert on_disk["anytime"] == {"max_iters": 16}
    plain = export_script.export(tmp_path / "plain", config=graft_cpu(), random_seed=0,
                                 parity_size=(64, 256), iters=2)
    assert "anytime" not in plain
    with pytest.raises(ValueError, match="max_iters"):
        export_script.export(tmp_path / "zero", config=graft_cpu(), random_seed=0,
                             parity_size=(64, 256), iters=2, max_iters=0)
    assert not (tmp_path / "zero" / "model.json").exists()


def test_damping_is_written_beside_the_cap(tmp_path):
    """export --damping AFTER:RATE: `anytime.damping` (CONTRACT.md §4, graftd's loop); it needs
    a cap, and a rate that settles."""
    import export as export_script
    from graft_models import graft_cpu
    from graft_models.anytime import Damping

    manifest = export_script.export(tmp_path / "damped", config=graft_cpu(), random_seed=0,
                                    parity_size=(64, 256), iters=2, max_iters=32,
                                    damping=Damping.parse("8:0.7"))
    assert manifest["anytime"] == {"max_iters": 32, "damping": {"after": 8, "rate": 0.7}}
    with pytest.raises(ValueError, match="max_iters"):
        export_script.export(tmp_path / "uncapped", config=graft_cpu(), random_seed=0,
                             parity_size=(64, 256), iters=2, damping=Damping(8, 0.7))
    for bad in ["0:0.5", "8:1.0", "8:-0.1"]:
        with pytest.raises(ValueError, match="damping"):
            Damping.parse(bad)
    # The Python twin of graftd's loop applies it: rate 0 freezes the answer after `after`
    # steps, bit for bit; the steps before it are the undamped loop's.
    frozen = export_script.export(tmp_path / "frozen", config=graft_cpu(), random_seed=0,
                                  parity_size=(64, 256), iters=2, max_iters=8, damping=Damping(2, 0.0))
    assert frozen["anytime"]["damping"] == {"after": 2, "rate": 0.0}
    plain_dir = tmp_path / "plain"
    export_script.export(plain_dir, config=graft_cpu(), random_seed=0, parity_size=(64, 256), iters=2)
    rng = np.random.default_rng(1)
    images = {n: (rng.random((1, 3, 64, 256)) * 255).astype(np.float32) for n in ("left", "right")}
    init = np.full((1, 1, 64, 256), 8.0, np.float32)
    damped = GraphRunner(tmp_path / "frozen").run(images, init, 5)
    undamped = GraphRunner(plain_dir).run(images, init, 5)
    assert np.array_equal(damped[1], undamped[1])
    assert np.array_equal(damped[4], damped[1])
    assert not np.array_equal(undamped[4], undamped[1])
