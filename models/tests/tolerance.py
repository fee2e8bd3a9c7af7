"""Tolerances that scale with what they compare, so that no test depends on which CPU runs it.

float32 results of the same graph or filter differ in the last bits between CPUs (AVX2 vs
AVX-512 kernels, OpenCV's SIMD/IPP dispatch): an absolute tolerance that is fine at 1 px
fails at 100 px. These tolerances are counted in float32 ulps of the compared tensor's
scale (its largest magnitude, at least 1), the unit in which kernels differ.
"""

import numpy as np

# Seen between an AVX2 EPYC and an AVX-512 Xeon on the golden graphs: at most 15 ulps of
# the tensor's scale (encoder.hidden0); 64 leaves a 4x margin and still catches any real
# change, which moves values by orders of magnitude more.
GRAPH_ULPS = 64


def scale_ulp(expected: np.ndarray) -> float:
    """One float32 ulp at the tensor's scale: max |expected|, at least 1."""
    scale = max(float(np.abs(expected).max(initial=0.0)), 1.0)
    return float(np.spacing(np.float32(scale)))


def assert_close_in_ulps(actual, expected, ulps: int, name: str = "") -> None:
    actual, expected = np.asarray(actual, np.float32), np.asarray(expected, np.float32)
    tol = ulps * scale_ulp(expected)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=tol, err_msg=f"{name} (tolerance {ulps} ulps = {tol:.3g})")
