"""The training-side IP-Basic port (graft_models.ipbasic): the reference's kernels, the exact
nearest-neighbour fill, and agreement with the golden cases the Rust pre-fill is checked
against (service/engine/tests/data/ipbasic, written by models/tools/make_ipbasic_golden.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graft_models import ipbasic
from tolerance import GRAPH_ULPS, assert_close_in_ulps

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "service" / "engine" / "tests" / "data" / "ipbasic"
KITTI = REPO.parent / "shared" / "data" / "kitti-object-sample"


def test_kernels_are_the_reference_ones():
    # DIAMOND_KERNEL_5, CROSS_KERNEL_3/5/7 as written out in depth_map_utils.py.
    diamond5 = [[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]]
    cross5 = [[0, 0, 1, 0, 0], [0, 0, 1, 0, 0], [1, 1, 1, 1, 1], [0, 0, 1, 0, 0], [0, 0, 1, 0, 0]]
    assert ipbasic.DIAMOND_KERNEL_5.tolist() == diamond5
    assert ipbasic.CROSS_KERNEL_5.tolist() == cross5
    assert ipbasic.CROSS_KERNEL_3.tolist() == [[0, 1, 0], [1, 1, 1], [0, 1, 0]]
    assert ipbasic.CROSS_KERNEL_7.sum() == 13 and ipbasic.CROSS_KERNEL_7[3].all()
    for n, k in [(5, ipbasic.FULL_KERNEL_5), (7, ipbasic.FULL_KERNEL_7), (9, ipbasic.FULL_KERNEL_9),
                 (31, ipbasic.FULL_KERNEL_31)]:
        assert k.shape == (n, n) and k.all() and k.dtype == np.uint8


def brute_nearest(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exhaustive search: smallest squared distance, then smallest row, then smallest column."""
    vy, vx = np.nonzero(valid)  # row-major: sorted by row, then column
    yy, xx = np.mgrid[0 : valid.shape[0], 0 : valid.shape[1]]
    d2 = (yy[..., None] - vy) ** 2 + (xx[..., None] - vx) ** 2
    best = np.argmin(d2, axis=2)  # first minimum = smallest (row, column)
    return vy[best], vx[best]


def test_nearest_is_exact_with_the_documented_tie_rule():
    rng = np.random.default_rng(3)
    for trial in range(40):
        h, w = rng.integers(1, 25, 2)
        valid = rng.random((h, w)) < [0.01, 0.05, 0.3, 0.8][trial % 4]
        valid[rng.integers(h), rng.integers(w)] = True
        rows, cols = ipbasic.nearest_indices(valid)
        brows, bcols = brute_nearest(valid)
        np.testing.assert_array_equal(rows, brows, err_msg=f"trial {trial}")
        np.testing.assert_array_equal(cols, bcols, err_msg=f"trial {trial}")


def test_nearest_fill_keeps_valid_pixels_and_leaves_an_empty_map_alone():
    depth = np.zeros((6, 9), np.float32)
    assert not ipbasic.nearest_fill(depth).any()
    depth[1, 2], depth[4, 7] = 5.0, 9.0
    filled = ipbasic.nearest_fill(depth)
    assert filled[1, 2] == 5.0 and filled[4, 7] == 9.0
    assert set(np.unique(filled)) == {5.0, 9.0}
    assert filled[0, 0] == 5.0 and filled[5, 8] == 9.0


@pytest.mark.parametrize("fill", [ipbasic.fill_in_fast, ipbasic.fill_in_multiscale, ipbasic.fill_dense])
def test_fills_leave_their_input_alone_and_keep_empty_maps_empty(fill):
    sparse = np.zeros((30, 40), np.float32)
    assert not fill(sparse).any()
    sparse[10, 10], sparse[20, 30] = 12.0, 40.0
    before = sparse.copy()
    out = fill(sparse)
    np.testing.assert_array_equal(sparse, before)
    assert out.dtype == np.float32 and out.shape == sparse.shape


def test_prefill_methods_and_disparity():
    sparse = np.zeros((20, 50), np.float32)
    sparse[10, 25] = 12.5
    assert (ipbasic.prefill(sparse) == pytest.approx(12.5, abs=1e-4))
    assert ipbasic.DEFAULT_METHOD == "fast_nearest"
    with pytest.raises(ValueError):
        ipbasic.prefill(sparse, "bogus")
    disp = ipbasic.depth_to_disparity(np.array([[0.0, 0.1, 10.0]], np.float32), 385.0)
    np.testing.assert_allclose(disp, [[0.0, 0.0, 38.5]])


def test_generator_reproduces_the_committed_golden_cases(tmp_path):
    subprocess.run([sys.executable, str(REPO / "models/tools/make_ipbasic_golden.py"), "--out", str(tmp_path)],
                   check=True, capture_output=True)
    committed = json.loads((GOLDEN / "manifest.json").read_text())
    fresh = json.loads((tmp_path / "manifest.json").read_text())
    assert [c["name"] for c in fresh["cases"]] == [c["name"] for c in committed["cases"]]
    for case in committed["cases"]:
        for name in [case["input"]] + [o["file"] for o in case["outputs"]]:
            a = np.fromfile(GOLDEN / name, "<f4")
            b = np.fromfile(tmp_path / name, "<f4")
            # OpenCV picks SIMD/IPP code paths by CPU, so blurred values may move by ulps.
            assert_close_in_ulps(b, a, GRAPH_ULPS, name)


@pytest.mark.skipif(not (KITTI / "velodyne" / "000001.bin").is_file(), reason="no KITTI sample")
def test_kitti_frame_with_300_points(tmp_path):
    subprocess.run([sys.executable, str(REPO / "models/tools/make_ipbasic_golden.py"), "--kitti", str(KITTI),
                    "--out", str(tmp_path)], check=True, capture_output=True)
    case = json.loads((tmp_path / "manifest.json").read_text())["cases"][0]
    shape = (case["height"], case["width"])
    load = lambda name: np.fromfile(tmp_path / f"kitti000001.{name}.f32", "<f4").reshape(shape)  # noqa: E731
    assert (load("input") > 0.1).sum() == 300
    # fill_in_fast grows a small blob per point: most of the frame stays empty.
    assert (load("fast") <= 0.1).mean() > 0.85
    assert (load("fast_nearest") > 0.1).all()
    assert (load("nearest") > 0.1).all()
