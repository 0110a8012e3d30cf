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

Both this net and the ``lite`` Matching Net (dicc.models.dicc.lite_unet) are a :class:`PairNet`,
the interface the Matching Net's split and fast paths run (dicc.models.matching).

The 3D variant (Baseline3D) replaces every 3x3 conv by a 3x3x3 conv and bilinear by trilinear
upsampling over (D, h, w).
"""

from __future__ import annotations

import abc

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dicc.models.folding import fold_batchnorm
from dicc.models.layers import conv_bn

_MODE = {2: "bilinear", 3: "trilinear"}
_CONV = {2: nn.Conv2d, 3: nn.Conv3d}


class PairNet(nn.Module, metaclass=abc.ABCMeta):
    """What the Matching Net's paths (dicc.models.dicc.matching_net.MatchingNet.cost) need of a
    network on the concatenated feature pair: a first stride-1 conv (``level0[0]``, the only
    layer that sees the pair, so that it can run split), :meth:`forward_from_first` for the
    rest, and an eval-only :meth:`inference_copy`. Subclasses build ``self.level0`` (conv + BN +
    ReLU) and implement :meth:`forward_from_first`."""

    level0: nn.Sequential

    @property
    def first_layer(self) -> nn.Module:
        """The conv that sees the raw input (the first module of ``level0``; BN and ReLU
        follow it). It is the only layer that does. The Matching Net's split path runs this
        conv itself (dicc.models.matching), so it must stay a stride-1 conv."""
        return self.level0[0]

    @abc.abstractmethod
    def forward_from_first(self, first: Tensor) -> Tensor:
        """The network after :attr:`first_layer`: its output (N, C0, *spatial) -> cost
        (N, 1, *spatial). ``forward`` is ``forward_from_first(first_layer(x))``, so an edit
        here changes every path."""

    def forward(self, x: Tensor) -> Tensor:
        return self.forward_from_first(self.first_layer(x))

    def inference_copy(self, channels_last: bool = True) -> PairNet:
        """An eval-only copy of this network, which must be in eval mode (BN fixed), without
        gradients, equal to it up to float rounding: every conv2d + BN block (as built by
        dicc.models.layers.conv_bn) has the BN folded into the conv, which gains a bias, and
        conv + ReLU blocks run as one dicc.models.fast_matching.ConvReLU; weights in
        channels_last. :attr:`first_layer` stays a conv (folded, its ReLU apart), so that it
        can still be run split."""
        return fold_batchnorm(self, channels_last, fuse_relu=True, keep=("level0",))


def upsample_to(x: Tensor, like: Tensor, dims: int = 2) -> Tensor:
    """``x`` (N, C, *spatial) resized (bi/trilinear, align_corners=False) to the spatial size of
    ``like``: the exact size, so that odd sizes work."""
    return F.interpolate(x, size=like.shape[2:], mode=_MODE[dims], align_corners=False)


class UNet(PairNet):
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

    def forward_from_first(self, first: Tensor) -> Tensor:
        return self.out(self._decode_levels(self.level0[1:](first))[0])

    def decode(self, x: Tensor) -> list[Tensor]:
        """Decoder output of every level, finest (level 0, input size) first."""
        return self._decode_levels(self.level0(x))

    def _decode_levels(self, skip0: Tensor) -> list[Tensor]:
        """Encoder and decoder from the output of ``level0`` (after its BN and ReLU)."""
        skips = [skip0]
        for down in self.down:
            skips.append(down(skips[-1]))
        x = skips.pop()
        outputs = []
        for i in reversed(range(len(self.down))):
            skip = skips.pop()
            x = upsample_to(x, skip, self.dims)
            x = self.fuse[i](torch.cat([self.reduce[i](x), skip], dim=1))
            outputs.append(x)
        return outputs[::-1]
