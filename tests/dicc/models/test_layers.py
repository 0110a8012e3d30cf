"""dicc.models.layers: the 3D convolutions' channels-last layout changes the layout only."""

from __future__ import annotations

import torch

import dicc
from dicc.models.layers import conv3d_channels_last


def test_conv3d_channels_last_moves_the_3d_weights_and_keeps_the_output():
    torch.manual_seed(0)
    model = dicc.build_model("baseline3d", max_disp=12).eval()
    left, right = torch.rand(1, 3, 48, 64), torch.rand(1, 3, 48, 64)
    with torch.no_grad():
        before = model(left, right)["disp"]
    convs = [m for m in model.modules() if isinstance(m, (torch.nn.Conv3d,
                                                          torch.nn.ConvTranspose3d))]
    assert conv3d_channels_last(model) == len(convs) > 0
    assert all(c.weight.is_contiguous(memory_format=torch.channels_last_3d)
               and not c.weight.is_contiguous() for c in convs)
    # The 2D Feature Net is left as built.
    assert all(m.weight.is_contiguous() for m in model.modules()
               if isinstance(m, torch.nn.Conv2d))
    with torch.no_grad():
        after = model(left, right)["disp"]
    torch.testing.assert_close(after, before, atol=1e-4, rtol=1e-4)
    assert conv3d_channels_last(dicc.build_model("dicc", max_disp=12)) == 0
