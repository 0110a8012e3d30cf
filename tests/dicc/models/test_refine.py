"""Refine Net: warping, the inputs each variant sees, and a residual on the coarse disparity."""

import pytest
import torch

import dicc
from dicc.models.refine import RefineNet, warp_right


def test_warp_with_a_constant_disparity_is_a_shift_with_zeros_outside():
    right = torch.rand(1, 3, 5, 12, generator=torch.Generator().manual_seed(0))
    warped = warp_right(right, torch.full((1, 5, 12), 4.0))
    assert torch.allclose(warped[..., 4:], right[..., :8], atol=1e-5)
    assert warped[..., :4].abs().max() == 0


def test_a_fractional_disparity_interpolates_linearly():
    right = torch.rand(1, 1, 3, 10, generator=torch.Generator().manual_seed(1))
    warped = warp_right(right, torch.full((1, 3, 10), 2.5))
    assert torch.allclose(warped[..., 3:], (right[..., 1:8] + right[..., :7]) / 2, atol=1e-5)


EXTRA_SHAPES = {"plain": None, "entropy": (2, 9, 15), "warp": (2, 3, 9, 15)}


@pytest.mark.parametrize("inputs", sorted(EXTRA_SHAPES))
def test_refine_inputs(inputs):
    net = RefineNet(inputs).eval()
    shape = EXTRA_SHAPES[inputs]
    extra = None if shape is None else torch.rand(shape)
    with torch.no_grad():
        refined = net(torch.rand(2, 9, 15) * 20, torch.rand(2, 3, 9, 15), extra)
    assert refined.shape == (2, 9, 15) and refined.min() >= 0
    first = net.disparity_stem[0].in_channels, net.image_stem[0].in_channels
    assert first == {"plain": (1, 3), "entropy": (2, 3), "warp": (1, 6)}[inputs]


def test_refine_predicts_a_residual_of_the_coarse_disparity(small_pair):
    # With the last conv zeroed the refine net is the identity (then ReLU) on disp_coarse.
    model = dicc.build_model("dicc", max_disp=12).eval()
    torch.nn.init.zeros_(model.refine.residual.weight)
    torch.nn.init.zeros_(model.refine.residual.bias)
    with torch.no_grad():
        out = model(*small_pair)
    assert out["disp"] is not out["disp_coarse"]
    assert torch.allclose(out["disp"], out["disp_coarse"])


def test_unknown_refine_inputs():
    with pytest.raises(ValueError, match="unknown refine inputs"):
        RefineNet("edges")
