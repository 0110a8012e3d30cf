"""Shift machinery: right (y, x - s) next to left (y, x), zeros outside; parallel == chunked."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dicc.models.matching import as_shift_list, match_candidates, shift_right_features


def _shifted_by_hand(feat, s):
    out = torch.zeros_like(feat)
    width = feat.shape[-1]
    for x in range(width):
        if 0 <= x - s < width:
            out[..., x] = feat[..., x - s]
    return out


@settings(max_examples=20, deadline=None, derandomize=True)
@given(shifts=st.lists(st.integers(-9, 9), min_size=1, max_size=6))
def test_shift_right_features_matches_the_definition(shifts):
    feat = torch.randn(2, 3, 2, 7, generator=torch.Generator().manual_seed(0))
    shifted = shift_right_features(feat, shifts)
    assert shifted.shape == (2, len(shifts), 3, 2, 7)
    for i, s in enumerate(shifts):
        assert torch.equal(shifted[:, i], _shifted_by_hand(feat, s))


def _sad(left, right_shifted):
    # A toy per-pair cost: channel-summed absolute difference, plus a 3x3 blur so that
    # neighbouring pixels matter (as in any real matching net).
    diff = (left - right_shifted).abs().sum(1, keepdim=True)
    return torch.nn.functional.avg_pool2d(diff, 3, stride=1, padding=1).squeeze(1)


@settings(max_examples=20, deadline=None, derandomize=True)
@given(
    shifts=st.lists(st.integers(-5, 12), min_size=1, max_size=9),
    chunk_size=st.integers(1, 10),
)
def test_chunked_equals_parallel_and_slices_follow_the_shift_order(shifts, chunk_size):
    generator = torch.Generator().manual_seed(1)
    left, right = torch.randn(2, 2, 3, 4, 16, generator=generator)
    parallel = match_candidates(_sad, left, right, shifts, "parallel")
    chunked = match_candidates(_sad, left, right, shifts, "chunked", chunk_size)
    assert parallel.shape == (2, len(shifts), 4, 16)
    assert torch.allclose(parallel, chunked, atol=1e-6)
    for i, s in enumerate(shifts):
        assert torch.allclose(parallel[:, i], _sad(left, _shifted_by_hand(right, s)), atol=1e-6)


def test_a_shifted_copy_is_found_at_its_shift():
    right = torch.randn(1, 4, 6, 30, generator=torch.Generator().manual_seed(2))
    left = _shifted_by_hand(right, 5)  # left (y, x) = right (y, x - 5)
    cost = match_candidates(_sad, left, right, range(10))
    assert (cost[0, :, :, 6:].argmin(0) == 5).all()


def test_shift_lists_and_modes_are_checked():
    assert as_shift_list(torch.tensor([3, -1])) == [3, -1]
    with pytest.raises(ValueError, match="shifts is empty"):
        as_shift_list([])
    with pytest.raises(ValueError, match="integers"):
        as_shift_list([True])
    feat = torch.zeros(1, 1, 2, 4)
    with pytest.raises(ValueError, match="unknown matching mode 'serial'"):
        match_candidates(_sad, feat, feat, [0], "serial")
