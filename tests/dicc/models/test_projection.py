"""Projection layer: soft-argmin over softmax(-cost), entropy, and upsampling alignment."""

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dicc.models.projection import project, upsample


def test_a_sharp_minimum_gives_its_index_and_zero_entropy():
    cost = torch.full((1, 6, 2, 3), 100.0)
    cost[:, 4] = 0.0
    disparity, entropy = project(cost)
    assert torch.allclose(disparity, torch.full((1, 2, 3), 4.0))
    assert entropy.abs().max() < 1e-6


def test_a_flat_cost_gives_the_mean_candidate_and_maximal_entropy():
    disparity, entropy = project(torch.zeros(2, 8, 3, 3))
    assert torch.allclose(disparity, torch.full((2, 3, 3), 3.5))
    assert torch.allclose(entropy, torch.full((2, 3, 3), math.log(8)))


def test_candidates_set_the_disparity_values():
    cost = torch.tensor([0.0, 50.0, 50.0]).view(1, 3, 1, 1)
    disparity, _ = project(cost, candidates=[-2, 5, 9])
    assert torch.allclose(disparity, torch.tensor([[[-2.0]]]))


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    costs=st.lists(st.floats(-30, 30), min_size=2, max_size=12),
)
def test_disparity_is_a_convex_combination_and_entropy_bounded(costs):
    cost = torch.tensor(costs).view(1, -1, 1, 1)
    disparity, entropy = project(cost)
    assert -1e-5 <= disparity.item() <= len(costs) - 1 + 1e-5
    assert -1e-6 <= entropy.item() <= math.log(len(costs)) + 1e-5
    # Lower cost = more probability: the arg-min candidate never loses to the arg-max one.
    p = torch.softmax(-cost.flatten(), 0)
    assert p[cost.flatten().argmin()] >= p[cost.flatten().argmax()]


def test_upsampling_scales_values_and_centres_cells_on_pixel_3j_plus_1():
    grid = torch.arange(12, dtype=torch.float32).view(1, 3, 4)
    full = upsample(grid, (9, 12), scale=3.0)
    assert full.shape == (1, 9, 12)
    # Cell (i, j) covers pixels 3i..3i+2 x 3j..3j+2; its value lands exactly on the centre.
    assert torch.allclose(full[:, 1::3, 1::3], 3.0 * grid, atol=1e-5)
    assert torch.allclose(upsample(torch.full((1, 2, 2), 5.0), (6, 6)), torch.full((1, 6, 6), 5.0))
