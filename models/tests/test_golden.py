"""models/golden/ and models/golden-census/ are what make_golden.py generates: regenerate
them and compare."""

import json
from pathlib import Path

import numpy as np
import pytest

import make_golden
from tolerance import GRAPH_ULPS, assert_close_in_ulps

MODELS = Path(__file__).resolve().parents[1]
GOLDEN = MODELS / "golden"
VARIANTS = list(make_golden.VARIANTS)


def load(directory: Path, entry: dict) -> np.ndarray:
    return np.fromfile(directory / entry["file"], dtype="<f4").reshape(entry["shape"])


@pytest.fixture(scope="module", params=VARIANTS)
def variant(request):
    return request.param


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory, exported, variant):
    # Same model as make_golden's (the variant, seed 0): reuse the session's export.
    graphs, _ = exported(variant, "graph")
    out = tmp_path_factory.mktemp(f"golden-{variant}")
    make_golden.generate(out, graphs_from=graphs, variant=variant)
    return out, MODELS / make_golden.VARIANTS[variant][1]


@pytest.mark.parametrize("variant", VARIANTS)
def test_golden_is_committed_and_small(variant):
    golden = MODELS / make_golden.VARIANTS[variant][1]
    assert (golden / "golden.json").exists(), f"run models/make_golden.py --variant {variant}"
    size = sum(p.stat().st_size for p in golden.iterdir())
    assert size < 4_000_000


def test_regeneration_reproduces_committed_golden(regenerated):
    regenerated, committed_dir = regenerated
    ours = json.loads((regenerated / "golden.json").read_text())
    committed = json.loads((committed_dir / "golden.json").read_text())
    assert ours["runs"] == committed["runs"] and ours["checks"] == committed["checks"]
    assert [t["name"] for t in ours["tensors"]] == [t["name"] for t in committed["tensors"]]
    for a, b in zip(ours["tensors"], committed["tensors"]):
        assert a["shape"] == b["shape"], a["name"]
        x, y = load(regenerated, a), load(committed_dir, b)
        if a["name"].startswith("frame."):
            assert np.array_equal(x, y), a["name"]  # inputs are generated bit-exactly
        else:
            # graph outputs differ in the last bits between CPUs (AVX2 vs AVX-512 kernels)
            assert_close_in_ulps(x, y, GRAPH_ULPS, a["name"])
    for graph in ("encoder", "update", "upsample", "mask"):
        assert (regenerated / f"{graph}.onnx").read_bytes() == (committed_dir / f"{graph}.onnx").read_bytes()


def test_golden_manifest_is_consistent():
    manifest = json.loads((GOLDEN / "golden.json").read_text())
    model = json.loads((GOLDEN / manifest["model"]).read_text())
    tensors = {t["name"]: t for t in manifest["tensors"]}
    for run in manifest["runs"]:
        spec = model["graphs"][run["graph"]]
        assert list(run["inputs"]) == [t["name"] for t in spec["inputs"]]
        assert list(run["outputs"]) == [t["name"] for t in spec["outputs"]]
        for name in list(run["inputs"].values()) + list(run["outputs"].values()):
            assert name in tensors
            assert (GOLDEN / tensors[name]["file"]).stat().st_size == 4 * int(np.prod(tensors[name]["shape"]))
    assert sum(r["graph"] == "update" for r in manifest["runs"]) == manifest["iterations"]
    init = load(GOLDEN, tensors["init.disp"])
    assert (init != 0).any(), "the golden case starts from a non-zero initial disparity"
