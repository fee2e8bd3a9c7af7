"""The training recipe shared by models/train.py, train_fusion.py, train_prefill.py and
default-recipe/train_fine.py: guidance sampling, crops and augmentation (`Sampler`, `Augment`),
RAFT-Stereo's sequence loss, one optimisation step, the training-time validation."""

from __future__ import annotations

import enum
import math

import cv2
import numpy as np
import torch

from .data import MAX_DISP, SimDataset, prefill_disparity, uniform_sparse
from .geometry import InputPadder
from .model import GraftStereo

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
                  gamma: float = 0.9, settle: float = 0.0) -> tuple[torch.Tensor, dict]:
    """L1 on disparity over valid pixels, weighted over iterations. preds: list of [B,1,H,W].

    `settle` > 0 adds `settle * w_t * mean|p_t - p_(t-1)|` for each iteration of the second
    half: a late update must pay for itself. Why: with L1 alone the late iterations keep
    moving pixels by a fraction of a pixel, which leaves EPE flat but raises Bad1 from t = 8 to
    t = 16 (held-out and training frames alike); a move that lowers the L1 by more than
    `settle` times its size is still worth making, so with `settle` < 1 only jitter is priced out.
    """
    weights = sequence_weights(len(preds), gamma)
    loss = gt.new_zeros(())
    for w, p in zip(weights, preds):
        err = (p.float() - gt).abs()
        loss = loss + w * err[valid].mean()
    late_moves = []
    if settle > 0 and len(preds) > 1:
        for t in range(max(1, len(preds) // 2), len(preds)):
            move = (preds[t].float() - preds[t - 1].float()).abs()[valid].mean()
            loss = loss + settle * weights[t] * move
            late_moves.append(move.detach())
    with torch.no_grad():
        epe = (preds[-1].float() - gt).abs()[valid]
        metrics = {"epe": epe.mean().item(), "bad1": (epe > 1).float().mean().item() * 100,
                   "bad3": (epe > 3).float().mean().item() * 100}
        if late_moves:
            metrics["late_move"] = torch.stack(late_moves).mean().item()
    return loss, metrics


# ---------------------------------------------------------------------------------------
# data
def photometric(img: np.ndarray, rng: np.random.Generator, gamma=(0.8, 1.25), gain=(0.8, 1.2),
                channel_gain=(0.95, 1.05), channel_gamma=None) -> np.ndarray:
    """Per-image brightness, contrast, gamma jitter and a small per-channel colour gain
    (the defaults: train.py's recipe; `channel_gamma` also varies the gamma per channel)."""
    x = img.astype(np.float32) / 255.0
    gamma = rng.uniform(*gamma)
    if channel_gamma is not None:  # drawn only when asked, so the default draws stay train.py's
        gamma = (gamma * rng.uniform(*channel_gamma, size=3)).astype(np.float32)
    x = np.power(np.clip(x, 0, 1), gamma)
    contrast = rng.uniform(0.8, 1.2)
    x = (x - x.mean()) * contrast + x.mean()
    x = x * rng.uniform(*gain) * rng.uniform(*channel_gain, size=3).astype(np.float32)
    return np.clip(x * 255.0, 0, 255).astype(np.float32)


class Augment(enum.Enum):
    """The Sampler's augmentation."""
    BASIC = "basic"  # photometric jitter per image: train.py's recipe
    SIM2REAL = "sim2real"  # wider jitter, camera defects per image, LiDAR defects (issue 36)


# SIM2REAL: how often each change happens (camera ones per image unless noted, LiDAR ones per sample)
SIM2REAL_P = {
    "blur": 0.3,  # per pair; a blurred pair has only one image blurred half the time
    "vignette": 0.4,
    "exposure": 0.5,
    "noise": 0.7,
    "jpeg": 0.4,
    "eraser": 0.5,  # right image only (RAFT-Stereo's eraser_aug_prob)
    "misregister": 0.5,
    "rescale": 0.3,  # of a misregistered sample: a scale change as well as the shift
    "range_noise": 0.8,
    "outliers": 0.5,
    "drop": 0.7,
}
SIM2REAL_PHOTOMETRIC = {"gamma": (0.7, 1.4), "gain": (0.7, 1.3), "channel_gain": (0.92, 1.08),
                        "channel_gamma": (0.93, 1.07)}
BLUR_SIGMA_PX = (0.3, 1.2)
DISPLAY_GAMMA = 2.2  # the images are display values; light-level changes act on linear ones


def _clip255(x: np.ndarray) -> np.ndarray:
    return np.clip(x, 0, 255).astype(np.float32)


def blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of `sigma` px (defocus, a soft lens, a little motion)."""
    return _clip255(cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REFLECT))


def vignette(img: np.ndarray, rng: np.random.Generator, strength=(0.1, 0.4)) -> np.ndarray:
    """Radial falloff 1 - k r^2 of the light (r = 1 at the farthest corner) about a random centre in the crop's middle half."""
    h, w = img.shape[:2]
    cy, cx = rng.uniform(0.25, 0.75) * (h - 1), rng.uniform(0.25, 0.75) * (w - 1)
    k = rng.uniform(*strength)
    yy, xx = np.ogrid[:h, :w]
    corner2 = max(cy, h - 1 - cy) ** 2 + max(cx, w - 1 - cx) ** 2
    r2 = ((yy - cy) ** 2 + (xx - cx) ** 2) / corner2
    falloff = (1.0 - k * r2) ** (1.0 / DISPLAY_GAMMA)
    return _clip255(img * falloff[..., None].astype(np.float32))


def exposure(img: np.ndarray, rng: np.random.Generator, stops=(-0.7, 0.7)) -> np.ndarray:
    """Exposure off by -0.7..+0.7 stops (light x 2^s): over-exposed highlights clip."""
    return _clip255(img * np.float32(2.0 ** (rng.uniform(*stops) / DISPLAY_GAMMA)))


def sensor_noise(img: np.ndarray, rng: np.random.Generator, read_dn=(0.5, 3.0), shot_dn2=(0.02, 0.25)) -> np.ndarray:
    """Gaussian read noise (sigma 0.5-3 DN) plus shot-like noise of variance k * signal (k 0.02-0.25 DN^2 per DN)."""
    read, k = rng.uniform(*read_dn), rng.uniform(*shot_dn2)
    sigma = np.sqrt(np.float32(read ** 2) + np.float32(k) * img)
    return _clip255(img + sigma * rng.standard_normal(img.shape, dtype=np.float32))


def jpeg(img: np.ndarray, rng: np.random.Generator, quality=(40, 90)) -> np.ndarray:
    """JPEG encode/decode at quality 40-90: 8x8 block and chroma artefacts (OpenCV's codec; Pillow is not in the venv)."""
    q = int(rng.integers(quality[0], quality[1] + 1))
    bgr = np.ascontiguousarray(np.rint(img[..., ::-1]).clip(0, 255).astype(np.uint8))
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32)


def erase(img: np.ndarray, rng: np.random.Generator, size_px=(50, 100)) -> np.ndarray:
    """1-2 rectangles of 50-100 px filled with the image's mean colour (RAFT-Stereo's eraser_transform): an occluder one camera sees."""
    out = img.copy()
    mean_colour = img.reshape(-1, 3).mean(axis=0)
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(1, 3))):
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        dx, dy = int(rng.integers(*size_px)), int(rng.integers(*size_px))
        out[y0:y0 + dy, x0:x0 + dx] = mean_colour
    return out


def camera(img: np.ndarray, rng: np.random.Generator, blur_sigma: float, occlude: bool) -> np.ndarray:
    """One image through SIM2REAL's camera, in the order light meets it: lens, exposure, an
    occluder (right image), sensor, the camera's processing, compression."""
    x = img.astype(np.float32)
    if blur_sigma > 0:
        x = blur(x, blur_sigma)
    if rng.uniform() < SIM2REAL_P["vignette"]:
        x = vignette(x, rng)
    if rng.uniform() < SIM2REAL_P["exposure"]:
        x = exposure(x, rng)
    if occlude and rng.uniform() < SIM2REAL_P["eraser"]:
        x = erase(x, rng)
    if rng.uniform() < SIM2REAL_P["noise"]:
        x = sensor_noise(x, rng)
    x = photometric(x, rng, **SIM2REAL_PHOTOMETRIC)
    if rng.uniform() < SIM2REAL_P["jpeg"]:
        x = jpeg(x, rng)
    return x


def sim2real_pair(left: np.ndarray, right: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """SIM2REAL's camera changes of a crop pair, drawn per image: two cameras never match exactly."""
    blurred = (False, False)
    if rng.uniform() < SIM2REAL_P["blur"]:
        blurred = (True, True) if rng.uniform() < 0.5 else ((True, False), (False, True))[int(rng.integers(2))]
    left_sigma, right_sigma = (rng.uniform(*BLUR_SIGMA_PX) if b else 0.0 for b in blurred)
    return camera(left, rng, left_sigma, occlude=False), camera(right, rng, right_sigma, occlude=True)


def misregister(ys: np.ndarray, xs: np.ndarray, shape: tuple[int, int], rng: np.random.Generator,
                shift_px=(0.1, 1.0), max_scale=0.003) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All points moved by one random 0.1-1 px offset (and sometimes scaled by up to +-0.3 % about
    the crop's centre), as a slightly wrong LiDAR-camera calibration moves them. Returns the new
    rows, columns, and which points stay inside the crop."""
    h, w = shape
    angle, length = rng.uniform(0, 2 * math.pi), rng.uniform(*shift_px)
    scale = 1.0 + rng.uniform(-max_scale, max_scale) if rng.uniform() < SIM2REAL_P["rescale"] else 1.0
    # The points' sub-pixel positions were lost to the pixel grid: with a random one restored, a
    # sub-pixel offset moves the right share of them by one pixel (a plain round would move none or all).
    fx = xs + rng.uniform(-0.5, 0.5, xs.size)
    fy = ys + rng.uniform(-0.5, 0.5, ys.size)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    nx = np.rint(cx + scale * (fx - cx) + length * math.cos(angle)).astype(np.int64)
    ny = np.rint(cy + scale * (fy - cy) + length * math.sin(angle)).astype(np.int64)
    inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
    return ny[inside], nx[inside], inside


def range_noise(disp: np.ndarray, fb: float, rng: np.random.Generator, sigma_m=(0.01, 0.03),
                sigma_per_m=(0.0, 0.002)) -> np.ndarray:
    """Depth noise of sigma s0 + s1 * Z m (s0 1-3 cm, s1 up to 2 mm per m of range), as disparity fb / (fb / d + noise)."""
    z = fb / disp
    sigma = rng.uniform(*sigma_m) + rng.uniform(*sigma_per_m) * z
    noisy = z + sigma * rng.standard_normal(z.size)
    return fb / np.maximum(noisy, 0.5 * z)  # the floor only guards d > 0: the noise is cm, z is m


def outliers(disp: np.ndarray, rng: np.random.Generator, share=(0.01, 0.02)) -> np.ndarray:
    """1-2 % of the points get a wrong depth, as a LiDAR a little off the camera sees past an
    edge: mostly the background (disparity x 0.3-0.8), else the foreground (x 1.25-2)."""
    n = int(round(disp.size * rng.uniform(*share)))
    pick = rng.choice(disp.size, size=n, replace=False)
    behind = rng.uniform(size=n) < 0.7
    out = disp.copy()
    out[pick] *= np.where(behind, rng.uniform(0.3, 0.8, n), rng.uniform(1.25, 2.0, n))
    return out


def lidar_realism(sparse: np.ndarray, fb: float, rng: np.random.Generator) -> np.ndarray:
    """SIM2REAL's LiDAR changes of one crop's sparse disparity (0 = no point): misregistration,
    range noise, outliers, dropped returns. Every kept point stays > 0 and finite."""
    ys, xs = np.nonzero(sparse > 0)
    disp = sparse[ys, xs].astype(np.float64)
    if disp.size == 0:
        return sparse.copy()
    if rng.uniform() < SIM2REAL_P["misregister"]:
        ys, xs, inside = misregister(ys, xs, sparse.shape, rng)
        disp = disp[inside]
    if rng.uniform() < SIM2REAL_P["range_noise"]:
        disp = range_noise(disp, fb, rng)
    if rng.uniform() < SIM2REAL_P["outliers"]:
        disp = outliers(disp, rng)
    if rng.uniform() < SIM2REAL_P["drop"]:  # dark, specular or absorbing surfaces return nothing
        keep = rng.uniform(size=disp.size) >= rng.uniform(0.0, 0.3)
        ys, xs, disp = ys[keep], xs[keep], disp[keep]
    out = np.zeros_like(sparse)
    np.maximum.at(out, (ys, xs), disp.astype(np.float32))  # two points on one pixel: the nearer wins
    return out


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
                 augment: bool | Augment = Augment.BASIC):
        # True / False: the older API (BASIC / none); subclasses test `self.augment` for truth
        self.augment = Augment.BASIC if augment is True else (augment or None)
        self.ds, self.crop, self.rng = ds, crop, rng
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
        fb = self.ds.focal_baseline(fid)
        if sparse is not None and self.augment is Augment.SIM2REAL:
            sparse = lidar_realism(sparse, fb, rng)
        init = make_guidance(gt_c, mode, fb, sparse)
        l_c, r_c = left[sl], right[sl]
        if self.augment is Augment.BASIC:
            l_c, r_c = photometric(l_c, rng), photometric(r_c, rng)
        elif self.augment is Augment.SIM2REAL:
            l_c, r_c = sim2real_pair(l_c, r_c, rng)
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


def train_step(model, optimizer, scheduler, batch, iters: int, amp: str, device, clip: float = 1.0,
               settle: float = 0.0):
    gt = batch["gt"]
    valid = (gt > 0) & (gt < MAX_DISP)
    with autocast_ctx(device, amp):
        # left_xyz / right_xyz: early fusion only (train_fusion.py); absent = None
        preds = model(batch["left"], batch["right"], batch["init"], iters=iters,
                      left_xyz=batch.get("left_xyz"), right_xyz=batch.get("right_xyz"))
    loss, metrics = sequence_loss(preds, gt, valid, settle=settle)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    metrics["loss"] = loss.item()
    return metrics
