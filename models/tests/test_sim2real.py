"""The Sampler's augmentation sets (graft_models.recipe.Augment): BASIC is train.py's recipe bit
for bit, SIM2REAL (issue 36) keeps the arrays valid and deterministic and changes what it says."""

import cv2
import numpy as np
import pytest

from graft_models import recipe
from graft_models.data import SimDataset, uniform_sparse

FB = 380.0  # px * m
CROP = (64, 160)


def _dataset(root, same_views=False, h=96, w=224, shift=8):
    """One textured frame with a constant-shift right view (or the same image twice), a sky band
    without ground truth and a beams_8-like guidance set."""
    rng = np.random.default_rng(0)
    for d in ("image_2", "image_3", "disp_occ_0", "calib", "sparse_beams_8"):
        (root / d).mkdir(parents=True)
    right = cv2.GaussianBlur(rng.integers(0, 256, (h, w + shift, 3), dtype=np.uint8), (3, 3), 0)
    left = right if same_views else np.roll(right, shift, axis=1)
    disp = np.full((h, w), float(shift), np.float32)
    disp[:12] = 0  # sky
    beams = np.zeros_like(disp)
    beams[20::9, ::2] = disp[20::9, ::2]
    save_rgb = lambda path, img: cv2.imwrite(str(path), cv2.cvtColor(img[:, :w], cv2.COLOR_RGB2BGR))  # noqa: E731
    save_rgb(root / "image_2" / "000000.png", left)
    save_rgb(root / "image_3" / "000000.png", right)
    cv2.imwrite(str(root / "disp_occ_0" / "000000.png"), (disp * 256).astype(np.uint16))
    cv2.imwrite(str(root / "sparse_beams_8" / "000000.png"), (beams * 256).astype(np.uint16))
    p2 = "700 0 112 0 0 700 48 0 0 0 1 0"
    p3 = f"700 0 112 {-FB} 0 700 48 0 0 0 1 0"
    (root / "calib" / "000000.txt").write_text(f"P2: {p2}\nP3: {p3}\n")
    return SimDataset(root)


@pytest.fixture
def ds(tmp_path):
    return _dataset(tmp_path)


# ---------------------------------------------------------------------------------------
# BASIC: the code it replaced, verbatim (recipe.py before issue 36)
def _photometric_before(img, rng):
    x = img.astype(np.float32) / 255.0
    gamma = rng.uniform(0.8, 1.25)
    x = np.power(np.clip(x, 0, 1), gamma)
    contrast = rng.uniform(0.8, 1.2)
    x = (x - x.mean()) * contrast + x.mean()
    x = x * rng.uniform(0.8, 1.2) * rng.uniform(0.95, 1.05, size=3).astype(np.float32)
    return np.clip(x * 255.0, 0, 255).astype(np.float32)


def _sample_before(sampler):
    rng = sampler.rng
    fid, left, right, gt, _, sl = sampler.draw_crop()
    gt_c = gt[sl]
    u = rng.uniform()
    mode = "zero" if u < recipe.GUIDANCE_P["zero"] else (
        "naive" if u < recipe.GUIDANCE_P["zero"] + recipe.GUIDANCE_P["naive"] else "ipbasic")
    sparse = None if mode == "zero" else sampler.draw_sparse(fid, gt, sl)
    init = recipe.make_guidance(gt_c, mode, sampler.ds.focal_baseline(fid), sparse)
    l_c, r_c = _photometric_before(left[sl], rng), _photometric_before(right[sl], rng)
    return {"left": np.ascontiguousarray(l_c.transpose(2, 0, 1), np.float32),
            "right": np.ascontiguousarray(r_c.transpose(2, 0, 1), np.float32),
            "gt": gt_c[None].astype(np.float32), "init": init[None].astype(np.float32), "mode": mode}


@pytest.mark.parametrize("augment", [recipe.Augment.BASIC, True, "default"])
def test_basic_is_the_recipe_it_replaced_bit_for_bit(ds, augment):
    args = () if augment == "default" else (augment,)
    new = recipe.Sampler(ds, CROP, np.random.default_rng(5), *args)
    old = recipe.Sampler(ds, CROP, np.random.default_rng(5))
    modes = set()
    for _ in range(10):
        a, b = new.sample(), _sample_before(old)
        modes.add(a["mode"])
        assert a["mode"] == b["mode"]
        for k in ("left", "right", "gt", "init"):
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    assert modes == {"zero", "naive", "ipbasic"}
    assert new.rng.bit_generator.state == old.rng.bit_generator.state  # no extra draws


def test_photometric_defaults_are_the_old_jitter():
    img = np.random.default_rng(1).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    assert np.array_equal(recipe.photometric(img, np.random.default_rng(2)),
                          _photometric_before(img, np.random.default_rng(2)))


def test_no_augmentation_leaves_the_images_alone(ds):
    s = recipe.Sampler(ds, CROP, np.random.default_rng(0), augment=False).sample()
    assert s["left"].max() > 1 and np.array_equal(s["left"], np.rint(s["left"]))  # camera bytes


# ---------------------------------------------------------------------------------------
# SIM2REAL
@pytest.fixture(params=["as shipped", "every change"])
def sim2real_p(request, monkeypatch):
    if request.param == "every change":  # every code path, every time
        monkeypatch.setattr(recipe, "SIM2REAL_P", {k: 1.0 for k in recipe.SIM2REAL_P})
    return request.param


def test_sim2real_samples_are_valid(ds, sim2real_p):
    sampler = recipe.Sampler(ds, CROP, np.random.default_rng(3), recipe.Augment.SIM2REAL)
    for _ in range(8):
        s = sampler.sample()
        for k in ("left", "right"):
            assert s[k].shape == (3, *CROP) and s[k].dtype == np.float32
            assert np.isfinite(s[k]).all() and s[k].min() >= 0 and s[k].max() <= 255
        assert s["init"].shape == s["gt"].shape == (1, *CROP) and s["init"].dtype == np.float32
        assert np.isfinite(s["init"]).all() and s["init"].min() >= 0
        if s["mode"] != "zero":
            assert s["init"].max() > 0


def test_sim2real_is_deterministic_per_seed(ds):
    draw = lambda seed: [recipe.Sampler(ds, CROP, np.random.default_rng(seed), recipe.Augment.SIM2REAL).sample()  # noqa: E731
                         for _ in range(1)][0]
    a, b, c = draw(11), draw(11), draw(12)
    for k in ("left", "right", "gt", "init"):
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["left"], c["left"])


def test_sim2real_changes_left_and_right_independently(tmp_path):
    # the same image in both views: whatever differs is the augmentation's
    ds = _dataset(tmp_path, same_views=True)
    sampler = recipe.Sampler(ds, CROP, np.random.default_rng(4), recipe.Augment.SIM2REAL)
    raw = ds.left(ds.ids[0]).astype(np.float32)
    mean_gaps = []
    for _ in range(8):
        s = sampler.sample()
        assert not np.array_equal(s["left"], s["right"])
        mean_gaps.append(np.abs(s["left"].mean(axis=(1, 2)) - s["right"].mean(axis=(1, 2))).max())
    assert np.median(mean_gaps) > 2.0  # DN: gains, gammas, exposure drawn per image
    basic = recipe.Sampler(ds, CROP, np.random.default_rng(4), recipe.Augment.BASIC).sample()
    assert raw.std() > 10 and not np.array_equal(basic["left"], basic["right"])


def _points(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(2.0, 120.0, CROP).astype(np.float32)  # 3-190 m
    return uniform_sparse(gt, n, rng)


def _only(monkeypatch, *changes):
    monkeypatch.setattr(recipe, "SIM2REAL_P", {k: float(k in changes) for k in recipe.SIM2REAL_P})


def test_lidar_changes_keep_points_positive_and_drop_some(monkeypatch):
    sparse = _points()
    n = (sparse > 0).sum()
    _only(monkeypatch, *recipe.SIM2REAL_P)
    for seed in range(5):
        out = recipe.lidar_realism(sparse, FB, np.random.default_rng(seed))
        assert out.dtype == np.float32 and out.shape == sparse.shape
        assert np.isfinite(out).all() and out.min() >= 0
        kept = out[out > 0]
        assert 0.6 * n <= kept.size < n
    _only(monkeypatch)
    assert np.array_equal(recipe.lidar_realism(sparse, FB, np.random.default_rng(0)), sparse)


def test_each_lidar_change_does_what_it_says(monkeypatch):
    sparse = _points()
    known = sparse > 0
    n = known.sum()
    _only(monkeypatch, "drop")
    dropped = [recipe.lidar_realism(sparse, FB, np.random.default_rng(s)) for s in range(6)]
    for out in dropped:  # a subset of the points, values untouched
        assert np.array_equal(out[out > 0], sparse[out > 0]) and (out > 0).sum() >= 0.7 * n
    assert any((out > 0).sum() < 0.95 * n for out in dropped)

    _only(monkeypatch, "range_noise")
    out = recipe.lidar_realism(sparse, FB, np.random.default_rng(0))
    assert np.array_equal(out > 0, known)
    z, z_noisy = FB / sparse[known], FB / out[known]
    assert 0 < np.abs(z_noisy - z).mean() and np.abs(z_noisy - z).max() < 2.0  # m: cm-level, grows with range

    _only(monkeypatch, "outliers")
    out = recipe.lidar_realism(sparse, FB, np.random.default_rng(0))
    changed = (out[known] != sparse[known]).mean()
    assert 0.005 <= changed <= 0.025 and np.array_equal(out > 0, known)

    _only(monkeypatch, "misregister")
    sparse = _points(300)  # LiDAR-like density: few points land on one pixel
    ys, xs = np.nonzero(sparse > 0)
    for seed in range(4):
        out = recipe.lidar_realism(sparse, FB, np.random.default_rng(seed))
        ys2, xs2 = np.nonzero(out > 0)
        assert not np.array_equal(out, sparse) and ys2.size > 0.9 * ys.size
        assert np.isin(out[out > 0], sparse[sparse > 0]).all()  # moved, not changed
        shift = np.hypot(xs2.mean() - xs.mean(), ys2.mean() - ys.mean())
        assert shift < 1.5  # px: a small misregistration, not a different scan
