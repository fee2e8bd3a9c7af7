"""Early fusion (GRAFT-Stereo paper §4.3, "Early fusion for enhanced cost volume"): the XYZ
input channels of the full model, built exactly as the engine's `service/engine/src/fusion.rs`
(`XyzChannels`: `add_sparse_depth` + `add_top_k`) builds them, for a crop of a frame.

Two sources of 3-D points, as in the paper: the input (LiDAR) points, and the top-K most
confident pixels of the neural pre-fill that hold no input point (paper: the top 1000 per
frame; a crop gets K = round(1000 * crop area / frame area)). Each point is the back-
projection through P2 of its full-frame pixel centre at its depth, X = M^-1 (w [u, v, 1] - t)
with P2 = [M | t]; its X, Y, Z (metres, left rectified camera frame) are written at the
nearest pixel, floor(p + 0.5), of its projection with P2 into the left crop and with P3
into the right crop (the same crop window), the nearer (smaller Z) point winning a pixel;
0 elsewhere (models/CONTRACT.md, "Early fusion").

Also here: running the frozen pre-fill on a crop (`neural_prefill`, as the engine does it),
and widening a late-fusion model's encoder input to RGB + XYZ (`widen_input`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from .config import GraftConfig
from .model import GraftStereo
from .prefill_net import PAD_MULTIPLE, VALID_THRESHOLD, PrefillNet, keep_points

TOP_K_PER_FRAME = 1000  # paper §4.3: the top-1000 confident pre-filled points
NEURAL_MAX_DISPARITY = 256.0  # service/engine/src/engine/mod.rs: predictions no nearer than f*b/256
MAX_DEPTH_M = 80.0  # ProjectionConfig::default().max_depth_m: and no farther than the LiDAR range


def top_k_for(crop_hw: tuple[int, int], frame_hw: tuple[int, int], per_frame: int = TOP_K_PER_FRAME) -> int:
    """K for a crop: the frame's K scaled by the area (round half up)."""
    return int(math.floor(per_frame * crop_hw[0] * crop_hw[1] / (frame_hw[0] * frame_hw[1]) + 0.5))


# ---------------------------------------------------------------------------------------
@torch.no_grad()
def neural_prefill(model: PrefillNet, image: np.ndarray, sparse_depth: np.ndarray, focal_baseline: float,
                   max_depth: float = MAX_DEPTH_M) -> tuple[np.ndarray, np.ndarray]:
    """Frozen pre-fill on one image (HxWx3 RGB 0..255, sparse depth HxW metres, 0 = none):
    pads to 32 (image: edge replication, depth: zeros; prefill.json), runs the net in eval
    mode, keeps the input points (depth, confidence 1: keep_points) and clamps the
    predictions to [f*b/256, max_depth] as the engine does. -> depth, confidence (HxW f32)."""
    was_training = model.training
    model.eval()
    h, w = sparse_depth.shape
    ph, pw = (-h) % PAD_MULTIPLE, (-w) % PAD_MULTIPLE
    l, r, t, b = pw // 2, pw - pw // 2, ph // 2, ph - ph // 2
    dev = next(model.parameters()).device
    img = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1), np.float32))[None].to(dev)
    sp = torch.from_numpy(np.ascontiguousarray(sparse_depth, np.float32))[None, None].to(dev)
    img, sp = F.pad(img, (l, r, t, b), mode="replicate"), F.pad(sp, (l, r, t, b))
    depth, conf = model(img, sp)
    depth = depth.clamp(min=float(focal_baseline) / NEURAL_MAX_DISPARITY, max=max(max_depth, float(focal_baseline) / NEURAL_MAX_DISPARITY))
    depth, conf = keep_points(depth, conf, sp)
    model.train(was_training)
    crop = lambda x: x[0, 0, t:t + h, l:l + w].cpu().numpy().astype(np.float32)  # noqa: E731
    return crop(depth), crop(conf)


# ---------------------------------------------------------------------------------------
def top_k_pixels(depth: np.ndarray, confidence: np.ndarray, exclude: np.ndarray, k: int) -> np.ndarray:
    """Flat indices of the k most confident pixels with depth > 0.1 m, finite confidence and
    no input point (exclude <= 0.1 m); ties to the lower index (fusion.rs `add_top_k`)."""
    d, c, e = depth.ravel(), confidence.ravel(), exclude.ravel()
    cand = np.flatnonzero((d > VALID_THRESHOLD) & np.isfinite(c) & ~(e > VALID_THRESHOLD))
    if k <= 0 or cand.size == 0:
        return cand[:0]
    # stable sort on -confidence: equal confidences keep their (ascending) index order
    order = np.argsort(-c[cand].astype(np.float64), kind="stable")
    return cand[order[:k]]


def back_project(p2: np.ndarray, u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """X = M^-1 (w [u, v, 1] - t), P2 = [M | t] (fusion.rs `back_project`): the point that P2
    projects to (u, v) with third coordinate w. -> [N, 3] float64."""
    m, t = p2[:, :3].astype(np.float64), p2[:, 3].astype(np.float64)
    rhs = np.stack([u * w, v * w, w], axis=0).astype(np.float64) - t[:, None]
    return (np.linalg.inv(m) @ rhs).T  # the inverse, then a product: as fusion.rs (`left_inverse`)


def _nearest_pixel(p: np.ndarray, points: np.ndarray, x0: int, y0: int, h: int, w: int):
    """Flat crop index of each point's nearest pixel under projection p (-1 if outside or
    behind the camera), as fusion.rs `pixel` on the full frame, minus the crop offset."""
    hom = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ p.astype(np.float64).T
    z = hom[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.floor(hom[:, 0] / z + 0.5) - x0
        row = np.floor(hom[:, 1] / z + 0.5) - y0
    ok = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    idx = np.full(len(points), -1, np.int64)
    idx[ok] = row[ok].astype(np.int64) * w + col[ok].astype(np.int64)
    return idx


def splat(points: np.ndarray, idx: np.ndarray, h: int, w: int) -> np.ndarray:
    """[3, h, w] float32: each point's XYZ at its pixel (idx >= 0), the smallest Z winning
    (equal Z: the earlier point, as fusion.rs `Planes::write`)."""
    out = np.zeros((3, h * w), np.float32)
    keep = idx >= 0
    pts, idx = points[keep].astype(np.float32), idx[keep]
    if len(idx):
        order = np.argsort(pts[:, 2], kind="stable")
        first = np.unique(idx[order], return_index=True)[1]  # first = nearest per pixel
        sel = order[first]
        out[:, idx[sel]] = pts[sel].T
    return out.reshape(3, h, w)


def xyz_maps(sparse_depth: np.ndarray, depth: np.ndarray, confidence: np.ndarray, p2: np.ndarray,
             p3: np.ndarray, x0: int, y0: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Left and right XYZ channels [3, h, w] of a crop at (x0, y0) of the frame.

    sparse_depth: the input points (metres, 0 = none); depth, confidence: the pre-fill of
    the crop (input points kept). The points: every input pixel, then the k most confident
    pre-filled pixels without an input point, each back-projected at its full-frame pixel
    centre (u, v) = (x + x0, y + y0). The paper writes the same XYZ at both projections so
    the encoder sees matching pixels (§4.3)."""
    h, w = sparse_depth.shape
    inputs = np.flatnonzero(sparse_depth.ravel() > VALID_THRESHOLD)
    chosen = top_k_pixels(depth, confidence, sparse_depth, k)
    pix = np.concatenate([inputs, chosen])
    wz = np.concatenate([sparse_depth.ravel()[inputs], depth.ravel()[chosen]]).astype(np.float64)
    points = back_project(p2, (pix % w + x0).astype(np.float64), (pix // w + y0).astype(np.float64), wz)
    finite = np.isfinite(points).all(axis=1) & (points[:, 2] > 0)  # add_rect_point's guard
    points = points[finite]
    left_idx = _nearest_pixel(p2, points, x0, y0, h, w)
    # a point must land in the left image to be written at all (add_rect_point)
    right_idx = np.where(left_idx >= 0, _nearest_pixel(p3, points, x0, y0, h, w), -1)
    return splat(points, left_idx, h, w), splat(points, right_idx, h, w)


def fused_inputs(prefill: PrefillNet, image: np.ndarray, sparse_depth: np.ndarray, p2: np.ndarray,
                 p3: np.ndarray, x0: int, y0: int, frame_hw: tuple[int, int], focal_baseline: float):
    """Everything early fusion needs for one crop: (left_xyz, right_xyz, depth, confidence),
    the pre-fill's depth with the input points kept (for the late-fusion init: f*b/Z)."""
    depth, conf = neural_prefill(prefill, image, sparse_depth, focal_baseline)
    k = top_k_for(sparse_depth.shape, frame_hw)
    left, right = xyz_maps(sparse_depth, depth, conf, p2, p3, x0, y0, k)
    return left, right, depth, conf


# ---------------------------------------------------------------------------------------
def widen_input(late: GraftStereo, extra_channels: int = 3) -> GraftStereo:
    """The late-fusion model with `extra_channels` more encoder inputs (XYZ): every tensor
    copied, except the trunk's first convolution(s), whose new input channels are zero, so
    the fused model starts exactly at the late-fusion one for any XYZ input."""
    cfg: GraftConfig = late.cfg.replace(extra_channels=extra_channels)
    fused = late.blank_with_config(cfg)  # same kind: a census model stays one
    old = late.state_dict()
    new = fused.state_dict()
    if set(old) != set(new):
        raise ValueError("the models differ in more than the input width")
    widened = []
    for key, t in new.items():
        o = old[key]
        if o.shape == t.shape:
            new[key] = o.clone()
            continue
        # conv1.weight [out, in, k, k]: RGB (PixelUnshuffle'd: 3 f^2) channels come first
        if not (key.endswith("conv1.weight") and o.dim() == 4 and o.shape[0] == t.shape[0]
                and o.shape[2:] == t.shape[2:] and o.shape[1] < t.shape[1]):
            raise ValueError(f"unexpected shape change at {key}: {tuple(o.shape)} -> {tuple(t.shape)}")
        w = torch.zeros_like(t)
        w[:, : o.shape[1]] = o
        new[key] = w
        widened.append(key)
    if not widened:
        raise ValueError("nothing widened: is extra_channels already set?")
    fused.load_state_dict(new)
    return fused.train(late.training)
