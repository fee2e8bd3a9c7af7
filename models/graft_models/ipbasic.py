"""IP-Basic depth completion (Ku et al., "In Defense of Classical Image Processing", 2018):
the training-side port of graftd's pre-fill (`service/engine/src/prefill/`).

`fill_in_fast` and `fill_in_multiscale` follow kujason/ip_basic
`ip_basic/depth_map_utils.py` step by step with the same OpenCV calls (so the same border
semantics: morphology ignores the border, `medianBlur` replicates it, `GaussianBlur` and
`bilateralFilter` reflect-101). Two deliberate differences, neither of which changes a
value: the input is never mutated (the reference's `fill_in_fast` works in place), and
`fill_in_multiscale` returns only the map (no `process_dict`).

`nearest_fill` is the nearest-neighbour completion (the GRAFT-Stereo paper's toy pre-fill):
every empty pixel takes the value of the valid pixel at the smallest Euclidean distance,
found with an exact separable distance transform (rows, then a lower envelope of parabolas
down each column) in integer arithmetic, with fixed tie rules (left before right, upper
before lower) that the Rust port shares, so the two give identical maps.

`fill_dense` is what the network is fed: `fill_in_fast`, then `nearest_fill` for whatever
fill_in_fast left empty (with ~300 LiDAR points that is most of the frame).

All maps are float32 depth in metres, 0 for "no depth"; a pixel is valid when > 0.1 m,
IP-Basic's own threshold.
"""

from __future__ import annotations

import cv2
import numpy as np

#: A pixel holds a depth when its value exceeds this (IP-Basic's threshold, metres).
VALID_THRESHOLD = 0.1
#: IP-Basic's inversion constant: depths are processed as `max_depth - d`.
MAX_DEPTH = 100.0


def full_kernel(size: int) -> np.ndarray:
    """A `size` x `size` square structuring element."""
    return np.ones((size, size), np.uint8)


def cross_kernel(size: int) -> np.ndarray:
    """A `size` x `size` plus sign: the centre row and the centre column."""
    kernel = np.zeros((size, size), np.uint8)
    kernel[size // 2, :] = 1
    kernel[:, size // 2] = 1
    return kernel


def diamond_kernel(size: int) -> np.ndarray:
    """A `size` x `size` diamond: |dy| + |dx| <= size // 2."""
    r = size // 2
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    return (np.abs(dy) + np.abs(dx) <= r).astype(np.uint8)


FULL_KERNEL_5 = full_kernel(5)
FULL_KERNEL_7 = full_kernel(7)
FULL_KERNEL_9 = full_kernel(9)
FULL_KERNEL_31 = full_kernel(31)
CROSS_KERNEL_3 = cross_kernel(3)
CROSS_KERNEL_5 = cross_kernel(5)
CROSS_KERNEL_7 = cross_kernel(7)
DIAMOND_KERNEL_5 = diamond_kernel(5)

BLUR_TYPES = ("bilateral", "gaussian")


def _check(depth_map: np.ndarray, blur_type: str) -> np.ndarray:
    if depth_map.ndim != 2:
        raise ValueError(f"expected a 2-D depth map, got shape {depth_map.shape}")
    if blur_type not in BLUR_TYPES:
        raise ValueError(f"blur_type must be one of {BLUR_TYPES}, got {blur_type!r}")
    return np.array(depth_map, dtype=np.float32, copy=True)


def _invert(depths: np.ndarray, max_depth: float) -> None:
    """In place: valid pixels d -> max_depth - d (IP-Basic's inversion, its own inverse)."""
    valid = depths > VALID_THRESHOLD
    depths[valid] = np.float32(max_depth) - depths[valid]


def _top_rows(depths: np.ndarray) -> np.ndarray:
    """Per column, the first row holding a valid value (0 for a column without any), which is
    what the reference's `np.argmax(mask, axis=0)` yields."""
    return np.argmax(depths > VALID_THRESHOLD, axis=0)


def _extend_to_top(depths: np.ndarray) -> None:
    """In place: copy each column's top valid value into every row above it."""
    top = _top_rows(depths)
    columns = np.arange(depths.shape[1])
    above = np.arange(depths.shape[0])[:, None] < top[None, :]
    depths[:] = np.where(above, depths[top, columns][None, :], depths)


def _below_top_mask(depths: np.ndarray) -> np.ndarray:
    """True from each column's top valid row downwards (every row of an empty column)."""
    top = _top_rows(depths)
    return np.arange(depths.shape[0])[:, None] >= top[None, :]


def fill_in_fast(
    depth_map: np.ndarray,
    max_depth: float = MAX_DEPTH,
    custom_kernel: np.ndarray = DIAMOND_KERNEL_5,
    extrapolate: bool = False,
    blur_type: str = "bilateral",
) -> np.ndarray:
    """Port of `depth_map_utils.fill_in_fast`. Returns a new float32 map; `depth_map` is
    left untouched."""
    depths = _check(depth_map, blur_type)

    _invert(depths, max_depth)
    depths = cv2.dilate(depths, custom_kernel)
    depths = cv2.morphologyEx(depths, cv2.MORPH_CLOSE, FULL_KERNEL_5)

    # Fill what is still empty from a 7x7 dilation.
    empty = depths < VALID_THRESHOLD
    dilated = cv2.dilate(depths, FULL_KERNEL_7)
    depths[empty] = dilated[empty]

    if extrapolate:
        _extend_to_top(depths)
        empty = depths < VALID_THRESHOLD
        dilated = cv2.dilate(depths, FULL_KERNEL_31)
        depths[empty] = dilated[empty]

    depths = cv2.medianBlur(depths, 5)

    if blur_type == "bilateral":
        # The whole map, empty pixels included, as the reference does.
        depths = cv2.bilateralFilter(depths, 5, 1.5, 2.0)
    else:
        valid = depths > VALID_THRESHOLD
        blurred = cv2.GaussianBlur(depths, (5, 5), 0)
        depths[valid] = blurred[valid]

    _invert(depths, max_depth)
    return depths


def fill_in_multiscale(
    depth_map: np.ndarray,
    max_depth: float = MAX_DEPTH,
    dilation_kernel_far: np.ndarray = CROSS_KERNEL_3,
    dilation_kernel_med: np.ndarray = CROSS_KERNEL_5,
    dilation_kernel_near: np.ndarray = CROSS_KERNEL_7,
    extrapolate: bool = False,
    blur_type: str = "bilateral",
) -> np.ndarray:
    """Port of `depth_map_utils.fill_in_multiscale` (without `show_process`). Returns a new
    float32 map."""
    depths_in = _check(depth_map, blur_type)

    # Depth bins, decided before inversion: near (0.1, 15], med (15, 30], far (30, inf).
    near = (depths_in > VALID_THRESHOLD) & (depths_in <= 15.0)
    med = (depths_in > 15.0) & (depths_in <= 30.0)
    far = depths_in > 30.0

    inverted = depths_in.copy()
    _invert(inverted, max_depth)

    # Each bin dilated with its own kernel (nearer objects are larger in the image), then
    # combined far to near so that near values win.
    dilated_far = cv2.dilate(inverted * far, dilation_kernel_far)
    dilated_med = cv2.dilate(inverted * med, dilation_kernel_med)
    dilated_near = cv2.dilate(inverted * near, dilation_kernel_near)
    combined = inverted.copy()
    for dilated in (dilated_far, dilated_med, dilated_near):
        hit = dilated > VALID_THRESHOLD
        combined[hit] = dilated[hit]

    closed = cv2.morphologyEx(combined, cv2.MORPH_CLOSE, FULL_KERNEL_5)

    # Median on valid pixels only, to remove outliers.
    despeckled = closed.copy()
    blurred = cv2.medianBlur(closed, 5)
    valid = closed > VALID_THRESHOLD
    despeckled[valid] = blurred[valid]

    # Fill holes below each column's top value from a 9x9 dilation.
    empty = ~(despeckled > VALID_THRESHOLD) & _below_top_mask(despeckled)
    dilated = cv2.dilate(despeckled, FULL_KERNEL_9)
    holes_filled = despeckled.copy()
    holes_filled[empty] = dilated[empty]

    extended = holes_filled.copy()
    if extrapolate:
        _extend_to_top(extended)
        top_mask = np.ones(extended.shape, dtype=bool)
    else:
        top_mask = _below_top_mask(holes_filled)

    # Large holes: six masked 5x5 dilations.
    out = extended.copy()
    for _ in range(6):
        empty = (out < VALID_THRESHOLD) & top_mask
        dilated = cv2.dilate(out, FULL_KERNEL_5)
        out[empty] = dilated[empty]

    blurred = cv2.medianBlur(out, 5)
    valid = (out > VALID_THRESHOLD) & top_mask
    out[valid] = blurred[valid]

    if blur_type == "gaussian":
        blurred = cv2.GaussianBlur(out, (5, 5), 0)
        valid = (out > VALID_THRESHOLD) & top_mask
        out[valid] = blurred[valid]
    else:
        # The reference reuses the mask of the median step here.
        blurred = cv2.bilateralFilter(out, 5, 0.5, 2.0)
        out[valid] = blurred[valid]

    _invert(out, max_depth)
    return out


def _nearest_in_rows(valid: np.ndarray) -> np.ndarray:
    """Per pixel, the column of the nearest valid pixel in the same row (ties: the left one);
    -1 in rows without any."""
    height, width = valid.shape
    x = np.arange(width)
    left = np.maximum.accumulate(np.where(valid, x, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, x, width)[:, ::-1], axis=1)[:, ::-1]
    take_left = (left >= 0) & ((right >= width) | (x - left <= right - x))
    return np.where(take_left, left, np.where(right < width, right, -1))


def nearest_indices(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact Euclidean nearest valid pixel of every pixel: `(rows, cols)`, each (H, W).

    Pass 1 finds the nearest valid column within each row; pass 2 runs, down every column,
    the lower envelope of the parabolas `(y - y')^2 + g(y')^2` over the rows y' that hold a
    valid pixel (Felzenszwalb & Huttenlocher's distance transform), vectorised across columns.
    Envelope breakpoints are kept as exact fractions (int64 numerator / denominator). Ties go
    to the upper row (a parabola is dropped when it only ties its neighbours).
    """
    valid = np.asarray(valid, dtype=bool)
    if valid.ndim != 2:
        raise ValueError(f"expected a 2-D mask, got shape {valid.shape}")
    height, width = valid.shape
    sites = np.flatnonzero(valid.any(axis=1))
    if sites.size == 0:
        raise ValueError("no valid pixel to take values from")
    row_col = _nearest_in_rows(valid)
    x = np.arange(width)
    g2 = (x[None, :] - row_col).astype(np.int64) ** 2  # meaningful only in site rows

    cols = np.arange(width)
    n_sites = sites.size
    # The stack of parabolas per column, flattened as [stack level * width + column]: the
    # site row of each level and where it takes over, as an exact fraction num / den.
    env_row = np.empty(n_sites * width, np.int64)
    env_num = np.zeros(n_sites * width, np.int64)
    env_den = np.ones(n_sites * width, np.int64)
    top = np.zeros(width, np.int64)
    env_row[:width] = sites[0]
    # The top of each stack, cached: its row p, g(p)^2 + p^2 and its take-over fraction.
    top_row = np.full(width, sites[0], np.int64)
    top_c = g2[sites[0]] + sites[0] * sites[0]
    top_num = np.zeros(width, np.int64)
    top_den = np.ones(width, np.int64)
    for q in sites[1:]:
        fq = g2[q] + q * q
        num = fq - top_c
        den = 2 * (q - top_row)
        # The new parabola overtakes the top one at num/den; the top one is dropped when
        # that is at or before where it took over (never the bottom one, which starts at -inf).
        drop = np.flatnonzero((top > 0) & (num * top_den <= top_num * den))
        while drop.size:
            top[drop] -= 1
            at = top[drop] * width + drop
            p = env_row[at]
            top_row[drop] = p
            top_c[drop] = g2[p, drop] + p * p
            top_num[drop] = env_num[at]
            top_den[drop] = env_den[at]
            num[drop] = fq[drop] - top_c[drop]
            den[drop] = 2 * (q - p)
            again = (top[drop] > 0) & (num[drop] * top_den[drop] <= top_num[drop] * den[drop])
            drop = drop[again]
        top += 1
        at = top * width + cols
        env_row[at] = q
        env_num[at] = num
        env_den[at] = den
        top_row[:] = q
        top_c = fq
        top_num = num
        top_den = den
    env_row = env_row.reshape(n_sites, width)
    env_num = env_num.reshape(n_sites, width)
    env_den = env_den.reshape(n_sites, width)

    # Row y belongs to the parabola whose interval holds it: the number of breakpoints
    # num/den strictly below y, i.e. those with floor(num/den) + 1 <= y.
    in_stack = (np.arange(n_sites)[:, None] >= 1) & (np.arange(n_sites)[:, None] <= top[None, :])
    first_row = np.clip(np.floor_divide(env_num, env_den) + 1, 0, height)
    starts = np.zeros((height + 1, width), np.int64)
    np.add.at(starts, (first_row[in_stack], np.broadcast_to(cols, in_stack.shape)[in_stack]), 1)
    segment = np.cumsum(starts[:height], axis=0)
    rows = env_row[segment, cols[None, :]]
    return rows, row_col[rows, cols[None, :]]


def nearest_fill(depth_map: np.ndarray) -> np.ndarray:
    """Nearest-neighbour completion: valid pixels (> 0.1) are kept, every other pixel takes the
    value of its nearest valid pixel. A map without valid pixels comes back unchanged."""
    depths = np.array(depth_map, dtype=np.float32, copy=True)
    valid = depths > VALID_THRESHOLD
    if not valid.any():
        return depths
    rows, cols = nearest_indices(valid)
    return np.where(valid, depths, depths[rows, cols])


def fill_dense(depth_map: np.ndarray, max_depth: float = MAX_DEPTH, extrapolate: bool = False,
               blur_type: str = "bilateral") -> np.ndarray:
    """`fill_in_fast`, then `nearest_fill` for the pixels it left empty: a dense map whenever
    the input holds at least one valid depth."""
    return nearest_fill(fill_in_fast(depth_map, max_depth, extrapolate=extrapolate, blur_type=blur_type))


METHODS = {
    "fast": fill_in_fast,
    "multiscale": fill_in_multiscale,
    "nearest": nearest_fill,
    "fast_nearest": fill_dense,
    "multiscale_nearest": lambda d: nearest_fill(fill_in_multiscale(d)),
}

#: The variant graftd uses by default (chosen by measurement, see service/engine/src/prefill/mod.rs).
DEFAULT_METHOD = "fast_nearest"


def prefill(depth_map: np.ndarray, method: str = DEFAULT_METHOD) -> np.ndarray:
    """Pre-fill a sparse depth map with one of `METHODS` (reference defaults)."""
    try:
        fill = METHODS[method]
    except KeyError:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}") from None
    return fill(depth_map)


def depth_to_disparity(depth_map: np.ndarray, focal_baseline: float) -> np.ndarray:
    """`f * b / Z` where the depth is valid (> 0.1), 0 elsewhere (float32)."""
    depths = np.asarray(depth_map, dtype=np.float32)
    valid = depths > VALID_THRESHOLD
    out = np.zeros(depths.shape, np.float32)
    out[valid] = (np.float32(focal_baseline) / depths[valid]).astype(np.float32)
    return out
