"""FLOPs of one forward (dicc.evaluation.scoring.flops): 2 per multiply-add of a convolution,
nothing for elementwise work, and the default DICC's fused oneDNN convolutions counted (the
plain counter misses them in eval, where the folded copies run)."""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from dicc.evaluation.scoring.flops import flop_counter, forward_flops
from dicc.hub.resolve import resolve_model, wrap_model


class OneConv(nn.Module):
    """A 3x3 conv from the left view's 3 channels to 1, plus an elementwise ReLU."""

    max_disp = 16

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 1, 3, padding=1)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.conv(left))[:, 0]


def test_a_convolution_costs_two_flops_per_multiply_add():
    loaded = wrap_model(OneConv(), "one-conv", "python", "cpu")
    assert forward_flops(loaded, (8, 12)) == 2 * 3 * 9 * 1 * 8 * 12


def test_the_fused_convolutions_of_the_default_net_are_counted():
    loaded = resolve_model("dicc", 24, "cpu", allow_untrained=True)
    left = torch.rand(1, 3, 48, 96)
    with torch.no_grad(), FlopCounterMode(display=False) as plain:
        loaded(left, left)
    counted = forward_flops(loaded, (48, 96))
    assert counted > plain.get_total_flops() > 0
    with torch.no_grad(), flop_counter() as again:
        loaded(left, left)
    assert again.get_total_flops() == counted
