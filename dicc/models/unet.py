"""The skip-connected U-Net of the Matching Net (paper section 3.1), in 2D or 3D.

Encoder: one 3x3 conv + BN + ReLU at the input scale (level 0), then four levels, each a
stride-2 3x3 conv followed by one 3x3 conv + BN + ReLU (widths 48, 64, 96, 128 in the paper).
Decoder, from coarse to fine: bilinear upsampling to the finer level's size, a 3x3 conv that
reduces the width to that level's, concatenation with the encoder's output at that level (the
skip connection) and one 3x3 conv + BN + ReLU that fuses both. A final 3x3 conv to one channel,
without BN or activation, gives the cost.

Design choices (the paper leaves them open): level 0 keeps 64 channels (the width of the
concatenated feature pair) and is filtered by one conv like every other scale; skips are
concatenated, then fused. With the paper's widths this is 1.125M parameters in 2D (paper
1.16M). Upsampling goes to the skip's exact size, so any input size works (odd sizes too);
the models pad to multiples of 16 cells anyway so that every level is aligned.

The 3D variant (Baseline3D) replaces every 3x3 conv by a 3x3x3 conv and bilinear by trilinear
upsampling over (D, h, w).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dicc.models.layers import conv_bn

_MODE = {2: "bilinear", 3: "trilinear"}
_CONV = {2: nn.Conv2d, 3: nn.Conv3d}


class UNet(nn.Module):
    """(N, in_channels, *spatial) -> (N, 1, *spatial), ``spatial`` of 2 or 3 sizes."""

    def __init__(
        self,
        in_channels: int = 64,
        level0: int = 64,
        widths: tuple[int, ...] = (48, 64, 96, 128),
        dims: int = 2,
    ) -> None:
        super().__init__()
        self.dims = dims
        self.level0 = conv_bn(in_channels, level0, dims=dims)
        levels = (level0, *widths)
        self.down = nn.ModuleList(
            nn.Sequential(
                conv_bn(levels[i], levels[i + 1], stride=2, dims=dims),
                conv_bn(levels[i + 1], levels[i + 1], dims=dims),
            )
            for i in range(len(widths))
        )
        self.reduce = nn.ModuleList(
            conv_bn(levels[i + 1], levels[i], dims=dims) for i in range(len(widths))
        )
        self.fuse = nn.ModuleList(
            conv_bn(2 * levels[i], levels[i], dims=dims) for i in range(len(widths))
        )
        self.out = _CONV[dims](level0, 1, kernel_size=3, padding=1)

    def decode(self, x: Tensor) -> list[Tensor]:
        """Decoder output of every level, finest (level 0, input size) first."""
        return self.decode_from_level0(self.level0(x))

    def decode_from_level0(self, first: Tensor) -> list[Tensor]:
        """:meth:`decode` given the output of ``level0`` (so that it can be computed another
        way, see dicc.models.fast_matching)."""
        skips = [first]
        for down in self.down:
            skips.append(down(skips[-1]))
        x = skips.pop()
        outputs = []
        for i in reversed(range(len(self.down))):
            skip = skips.pop()
            x = F.interpolate(x, size=skip.shape[2:], mode=_MODE[self.dims], align_corners=False)
            x = self.fuse[i](torch.cat([self.reduce[i](x), skip], dim=1))
            outputs.append(x)
        return outputs[::-1]

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.decode(x)[0])
