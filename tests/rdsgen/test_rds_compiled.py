"""The scene's, textures' and frame's compiled passes give the bits of the numpy expressions they
replaced (which is what keeps every frame of a seed as it was)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rdsgen.frame import DISP_QUANTUM, _quantise, _to_uint8
from rdsgen.scene import _add_wave, _extent, _scale_into
from rdsgen.texture import _blow_up, _dot_cells

FEW = settings(max_examples=12, deadline=None)


@FEW
@given(seed=st.integers(0, 2**31), rows=st.integers(1, 5), cols=st.integers(1, 9))
def test_extent_and_scaling_are_numpys(seed, rows, cols):
    rng = np.random.default_rng(seed)
    f = rng.normal(0, 3, (rows, cols))
    expected = (f.min(), f.max(), np.abs(np.diff(f, axis=1)).max(initial=0.0),
                np.abs(np.diff(f, axis=0)).max(initial=0.0))
    assert _extent(f) == expected
    offset, amp, lo, hi = rng.normal(), rng.uniform(0.1, 2), -1.0, 1.0
    assert _scale_into(f, offset, amp, lo, hi).tobytes() == np.clip(offset + amp * f, lo,
                                                                     hi).tobytes()


@FEW
@given(seed=st.integers(0, 2**31))
def test_wave_is_numpys_outer_products(seed):
    rng = np.random.default_rng(seed)
    f, a, b, amp = rng.normal(size=(4, 7)), rng.normal(size=7), rng.normal(size=4), rng.uniform()
    expected = f + amp * (np.outer(np.cos(b), np.cos(a)) - np.outer(np.sin(b), np.sin(a)))
    _add_wave(f, amp, np.cos(b), np.sin(b), np.cos(a), np.sin(a))
    assert f.tobytes() == expected.tobytes()


@FEW
@given(seed=st.integers(0, 2**31), cell=st.integers(1, 4), dtype=st.sampled_from([np.uint8,
                                                                                 np.bool_]))
def test_cells_blow_up_like_repeat_and_crop(seed, cell, dtype):
    rng = np.random.default_rng(seed)
    shape = (3, 11, 17)
    values = rng.integers(0, 2 if dtype is np.bool_ else 256,
                          (3, 11 // cell + 2, 17 // cell + 2)).astype(dtype)
    offsets = rng.integers(0, cell, (3, 2))
    big = values.repeat(cell, axis=1).repeat(cell, axis=2)
    expected = np.stack([big[k, oy: oy + 11, ox: ox + 17] for k, (oy, ox) in enumerate(offsets)])
    got = _blow_up(values, cell, offsets, np.empty(shape, dtype))
    assert np.array_equal(got, expected)


def test_dot_cells_are_the_masked_table_lookup():
    rng = np.random.default_rng(3)
    level, draws = rng.integers(1, 16, (2, 9, 13)), rng.random((2, 9, 13))
    lut = np.arange(16, dtype=np.uint8) * 7 + 33
    expected = level.copy()
    expected[draws >= 0.4] = 0
    assert np.array_equal(_dot_cells(level, draws, 0.4, lut), lut[expected])


@FEW
@given(seed=st.integers(0, 2**31), sigma=st.sampled_from([0.0, 0.5, 3.0, 8.0]))
def test_noisy_uint8_draws_and_rounds_like_numpy(seed, sigma):
    value = np.random.default_rng(seed).uniform(-20, 280, (7, 13)).astype(np.float32)
    hole = np.random.default_rng(seed + 1).random((7, 13)) < 0.2
    ours, numpys = np.random.default_rng(seed), np.random.default_rng(seed)
    noisy = value + rng_normal(numpys, sigma, value.shape).astype(np.float32)
    expected = np.where(hole, 0, np.clip(np.rint(noisy), 1, 255)).astype(np.uint8)
    assert np.array_equal(_to_uint8(value, hole, sigma, ours), expected)
    assert ours.random() == numpys.random()  # the same numbers were drawn, no more, no less


def rng_normal(rng: np.random.Generator, sigma: float, shape: tuple[int, int]) -> np.ndarray:
    """What the frame drew before the noise moved into _to_uint8 (nothing when sigma is 0)."""
    return rng.normal(0.0, sigma, shape) if sigma > 0 else np.zeros(shape)


@FEW
@given(seed=st.integers(0, 2**31))
def test_quantised_disparities_are_numpys(seed):
    disp = np.random.default_rng(seed).uniform(-300, 300, (5, 9)).astype(np.float32)
    disp[0, :3] = [0.5 * DISP_QUANTUM, 1.5 * DISP_QUANTUM, -2.5 * DISP_QUANTUM]  # ties to even
    expected = (np.rint(disp / DISP_QUANTUM) * DISP_QUANTUM).astype(np.float32)
    assert _quantise(disp).tobytes() == expected.tobytes()
