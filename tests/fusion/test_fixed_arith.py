"""The integer primitives of the fixed-point twin, against exact or float oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from suitlink.fusion import fixed

i32 = st.integers(-(2**31) + 1, 2**31 - 1)


@given(st.integers(-(2**40), 2**40), st.integers(0, 20))
def test_rshift_rounds_half_up(x: int, n: int) -> None:
    got = int(fixed.rshift(np.int64(x), n))
    assert got == math.floor(x / 2**n + 0.5) if n else got == x


@given(st.integers(-(2**31), 2**31), st.integers(-(2**31), 2**31).filter(lambda b: b != 0))
def test_div_round_is_nearest(a: int, b: int) -> None:
    got = int(fixed.div_round(np.int64(a), np.int64(b)))
    assert abs(got - a / b) <= 0.5 + 1e-9


@given(st.integers(1, 2**62))
def test_bit_length_is_pythons(x: int) -> None:
    assert int(fixed.bit_length(np.array([x], np.int64))[0]) == x.bit_length()


@given(st.integers(-(2**40), 2**40))
def test_sat32_clamps(x: int) -> None:
    assert int(fixed.sat32(np.int64(x))) == min(max(x, -(2**31)), 2**31 - 1)


def test_inv_sqrt_q30_over_its_range() -> None:
    x = np.unique(np.geomspace(2**10, 2**36, 4000).astype(np.int64))
    got = fixed.inv_sqrt_q30(x) / 2**30
    expect = 1.0 / np.sqrt(x / 2**30)
    np.testing.assert_allclose(got, expect, rtol=3e-9, atol=2e-9)
    assert int(fixed.inv_sqrt_q30(np.int64(0))) == 0


def test_sqrt_q30() -> None:
    x = np.linspace(0, 63.9, 3001)
    got = fixed.sqrt_q30((x * 2**30).astype(np.int64)) / 2**30
    np.testing.assert_allclose(got, np.sqrt(x), atol=1e-8)


@given(i32, i32)
def test_atan2_q30(y: int, x: int) -> None:
    got = int(fixed.atan2_q30(np.int64(y), np.int64(x))) / 2**30
    expect = math.atan2(y, x)
    if x < 0 and y == 0:  # ±π are the same angle
        assert abs(abs(got) - math.pi) < 8e-7
    else:
        assert abs(got - expect) < 8e-7


def test_mul_shift() -> None:
    a = np.array([3 << 30, -(5 << 29), 12345], np.int64)
    b = np.array([1 << 29, 1 << 30, -(1 << 30)], np.int64)
    np.testing.assert_array_equal(fixed.mul_shift(a, b, 30), [3 << 29, -(5 << 29), -12345])


def test_sqrt_wide_q30() -> None:
    xi = np.unique(np.geomspace(2**10, 2**61, 5000).astype(np.int64))
    got = fixed.sqrt_wide_q30(xi) / 2**30
    np.testing.assert_allclose(got, np.sqrt(xi / 2**30), rtol=3e-7, atol=2e-9)
    assert int(fixed.sqrt_wide_q30(np.int64(0))) == 0


@given(st.lists(st.integers(-(2**37) + 1, 2**37 - 1), min_size=3, max_size=3),
       st.integers(13, 32))  # from 13 on the result fits int64
def test_sum_squares_rshift_is_exact_beyond_the_plain_products(x: list[int], n: int) -> None:
    """Against Python's unbounded integers, where the plain int64 sum of squares wraps for any
    component beyond about 1.75 · 2^31."""
    expect = (sum(v * v for v in x) + (1 << (n - 1))) >> n
    assert int(fixed.sum_squares_rshift(np.array(x, np.int64), n)) == expect


def test_sum_squares_rshift_keeps_the_bits_of_the_plain_sum() -> None:
    rng = np.random.default_rng(3)
    x = rng.integers(-(2**30), 2**30, size=(2000, 3), dtype=np.int64)  # plain sum fits
    np.testing.assert_array_equal(fixed.sum_squares_rshift(x, 22),
                                  fixed.rshift(np.sum(x * x, axis=1), 22))
    with pytest.raises(ValueError, match=r"shift must be in 0\.\.32, got 33"):
        fixed.sum_squares_rshift(x, 33)
