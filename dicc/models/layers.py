"""Convolution blocks shared by every network part (2D and 3D)."""

from __future__ import annotations

import torch
from torch import nn

_CONV = {2: nn.Conv2d, 3: nn.Conv3d}
_NORM = {2: nn.BatchNorm2d, 3: nn.BatchNorm3d}
_ACT = {"relu": lambda: nn.ReLU(inplace=True), "leaky": lambda: nn.LeakyReLU(0.2, inplace=True)}


def conv_bn(
    in_channels: int,
    out_channels: int,
    *,
    kernel: int = 3,
    stride: int = 1,
    dilation: int = 1,
    padding: int | None = None,
    dims: int = 2,
    act: str | None = "relu",
) -> nn.Sequential:
    """Conv (no bias: BN follows) + BatchNorm + activation (``relu``, ``leaky`` = LeakyReLU 0.2,
    or None). ``padding`` defaults to "same" size."""
    if padding is None:
        padding = dilation * (kernel // 2)
    layers: list[nn.Module] = [
        _CONV[dims](
            in_channels,
            out_channels,
            kernel,
            stride=stride,
            padding=padding,
            dilation=dilation,
            bias=False,
        ),
        _NORM[dims](out_channels),
    ]
    if act is not None:
        layers.append(_ACT[act]())
    return nn.Sequential(*layers)


def conv3d_channels_last(module: nn.Module) -> int:
    """Store the weights of every 3D (transposed) convolution of ``module`` in
    ``channels_last_3d``, in place; the number of convolutions changed.

    Why: on the CPU a channels-last weight makes oneDNN compute the convolution, its output
    and its gradients in that layout, whatever the input's; a training step of Baseline3D,
    PSMNet and GwcNet (batch 4, 96x192, fp32) ran 1.19-1.30x faster so, measured in one run
    (``benchmarks/conv3d_layout.py``, docs/benchmarks.md). The values are unchanged (a layout,
    not a cast); checkpoints store them contiguous.
    """
    convs = [m for m in module.modules() if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d))]
    for conv in convs:
        conv.to(memory_format=torch.channels_last_3d)
    return len(convs)


def count_parameters(module: nn.Module) -> int:
    """Number of learnable parameters (BatchNorm running statistics are buffers, not counted)."""
    return sum(p.numel() for p in module.parameters())
