"""Integer arithmetic as a Cortex-M without FPU does it: int32 values, int64 products, rounding
shifts, saturation, Newton–Raphson square roots and a polynomial arctangent.

Every function works on numpy int64 arrays and is deterministic bit for bit on any machine: no
float enters any computation. ``Qm.n`` means a signed value with n fractional bits (value =
integer / 2^n).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "INT32_MAX",
    "INT32_MIN",
    "PI_Q30",
    "atan2_q30",
    "bit_length",
    "div_round",
    "inv_sqrt_q30",
    "mul_shift",
    "mul_shift_wide",
    "rshift",
    "sat32",
    "sqrt_q30",
    "sqrt_wide_q30",
    "sum_squares_rshift",
]

I64 = npt.NDArray[np.int64]
INT32_MAX = (1 << 31) - 1
INT32_MIN = -(1 << 31)
ONE_Q30 = 1 << 30
PI_Q30 = 3373259426  # round(π · 2^30)
HALF_PI_Q30 = 1686629713  # round(π/2 · 2^30)

# atan(t) ≈ t · Σ c_k t^(2k) on [0, 1], max error 8e-7 rad (least squares, Q30 coefficients)
_ATAN_Q30 = [
    round(c * ONE_Q30)
    for c in (0.99999659, -0.3331901, 0.19823293, -0.13294171, 0.08076284, -0.03461291, 0.0071513)
]


def rshift(x: npt.ArrayLike, n: int) -> I64:
    """Arithmetic right shift by n with rounding half up (n ≥ 0)."""
    v = np.asarray(x, np.int64)
    if n <= 0:
        return v << -n
    return (v + (1 << (n - 1))) >> n


def mul_shift(a: npt.ArrayLike, b: npt.ArrayLike, n: int) -> I64:
    """(a · b) >> n, rounded; the product must fit in int64."""
    return rshift(np.asarray(a, np.int64) * np.asarray(b, np.int64), n)


def mul_shift_wide(a: npt.ArrayLike, b: npt.ArrayLike, n: int) -> I64:
    """:func:`mul_shift` for a ≥ 0, b ≥ 0 whose product may exceed int64 (a < 2^31): b is split
    at bit n, so the result is exactly that of the wide product wherever the result fits."""
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    out: I64 = a * (b >> n) + rshift(a * (b & ((1 << n) - 1)), n)
    return out


def sum_squares_rshift(x: npt.ArrayLike, n: int) -> I64:
    """``rshift(Σ x², n)`` over the last axis, exact for |x| < 2^37 and 0 ≤ n ≤ 32 wherever the
    result fits int64: each x is split at bit 16 (``x = h·2^16 + l``, 0 ≤ l < 2^16), so that no
    partial sum leaves int64 where the plain sum of squares would (from |x| ≈ 1.75 · 2^31 for
    three components). Where the plain sum fits, the result is the same to the bit."""
    if not 0 <= n <= 32:
        raise ValueError(f"shift must be in 0..32, got {n}")
    v = np.asarray(x, np.int64)
    h, lo = v >> 16, v & 0xFFFF
    high = np.sum(h * h, axis=-1) << (32 - n)
    low = np.sum(((h * lo) << 17) + lo * lo, axis=-1)
    out: I64 = high + rshift(low, n)
    return out


def sat32(x: npt.ArrayLike) -> I64:
    """Saturate to the int32 range."""
    return np.clip(np.asarray(x, np.int64), INT32_MIN, INT32_MAX)


def div_round(a: npt.ArrayLike, b: npt.ArrayLike) -> I64:
    """a / b rounded to nearest (halves away from zero); b must not be zero."""
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    neg = (a < 0) != (b < 0)
    q = (np.abs(a) + np.abs(b) // 2) // np.abs(b)
    out: I64 = np.where(neg, -q, q)
    return out


def bit_length(x: I64) -> I64:
    """Number of significant bits of x > 0 (binary search over shifts, as CLZ would give)."""
    v = x.copy()
    n = np.ones(x.shape, np.int64)
    for step in (32, 16, 8, 4, 2, 1):
        big = (v >> step) > 0
        v = np.where(big, v >> step, v)
        n = np.where(big, n + step, n)
    return n


def _norm_shift(x: I64) -> I64:
    """Even shift k with x · 2^k in [2^30, 2^32), for x > 0."""
    k = 32 - bit_length(x)
    return k - (k & 1)


def inv_sqrt_q30(x: npt.ArrayLike) -> I64:
    """1/√v in Q30 for v = x / 2^30 > 0 (x ≤ 0 gives 0): even-shift normalisation to [1, 4),
    a two-piece linear start, then four Newton–Raphson steps y ← y (3 − v y²) / 2."""
    x = np.asarray(x, np.int64)
    pos = x > 0
    xs = np.where(pos, x, 1)
    k = _norm_shift(xs)
    m = np.where(k >= 0, xs << np.maximum(k, 0), xs >> np.maximum(-k, 0))  # [2^30, 2^32)
    # start: through (1, 1), (2, 1/√2) and (4, 1/2)
    lo = m < (2 << 30)
    y = np.where(lo, 1388233523 - mul_shift(314491699, m, 30),
                 981629338 - mul_shift(111189606, m, 30))
    for _ in range(4):
        y2 = mul_shift(y, y, 30)
        t = mul_shift(m, y2, 30)
        y = mul_shift(y, 3 * ONE_Q30 - t, 31)
    # 1/√x_value = 1/√m_value · 2^(k/2)
    half = k // 2
    out = np.where(half >= 0, y << np.maximum(half, 0), rshift_var(y, np.maximum(-half, 0)))
    return np.where(pos, out, 0)


def rshift_var(x: I64, n: I64) -> I64:
    """Rounded right shift by a per-element amount n ≥ 0."""
    bias = np.where(n > 0, np.int64(1) << np.maximum(n - 1, 0), 0)
    return (x + bias) >> n


def sqrt_q30(x: npt.ArrayLike) -> I64:
    """√v in Q30 for v = x / 2^30 in [0, 64), as v · (1/√v)."""
    x = np.asarray(x, np.int64)
    return mul_shift(x, inv_sqrt_q30(x), 30)


def sqrt_wide_q30(x: npt.ArrayLike) -> I64:
    """√v in Q30 for any v = x / 2^30 ≥ 0 (x < 2^62): v is scaled by 4^-s into the range of
    :func:`sqrt_q30` and the root scaled back by 2^s, so about 30 significant bits remain."""
    x = np.asarray(x, np.int64)
    over = np.maximum(bit_length(np.maximum(x, 1)) - 36, 0)  # bits above 64 in Q30
    s = (over + 1) >> 1
    out: I64 = sqrt_q30(rshift_var(x, 2 * s)) << s
    return out


def atan2_q30(y: npt.ArrayLike, x: npt.ArrayLike) -> I64:
    """atan2(y, x) in Q30 rad, in [−π, π]; inputs of any common scale, |x|, |y| < 2^31.

    An odd degree-13 polynomial on [0, 1] after octant folding: error below 8e-7 rad (0.00005°).
    """
    y = np.asarray(y, np.int64)
    x = np.asarray(x, np.int64)
    ax = np.abs(x)
    ay = np.abs(y)
    swap = ay > ax
    num = np.where(swap, ax, ay)
    den = np.where(swap, ay, ax)
    t = np.where(den > 0, div_round(num << 30, np.where(den > 0, den, 1)), 0)  # [0, 1] Q30
    t2 = mul_shift(t, t, 30)
    acc = np.full(t.shape, _ATAN_Q30[-1], np.int64)
    for c in reversed(_ATAN_Q30[:-1]):
        acc = mul_shift(acc, t2, 30) + c
    a = mul_shift(acc, t, 30)
    a = np.where(swap, HALF_PI_Q30 - a, a)
    a = np.where(x < 0, PI_Q30 - a, a)
    return np.where(y < 0, -a, a)
