"""The work of one forward pass in FLOPs, counted one way for every tool (``dicc bench``,
``dicc report``'s verdict): PyTorch's flop counter, 2 FLOPs per multiply-add, nothing for
elementwise work (BN, ReLU, adds, upsampling), and the fused oneDNN convolution of
dicc.models.fast_matching (which the counter does not know) counted as the convolution it is.
A classical method (SGBM) or an ONNX graph runs no torch operators: it counts 0.
"""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode, conv_flop_count

from dicc.hub.resolve import LoadedModel

# The size the field states a stereo network's cost at (KITTI's), and the range searched.
SIZE = (384, 1280)
MAX_DISP = 192


def _mkldnn_conv_flop(x_shape, w_shape, *args, out_shape=None, **kwargs) -> int:
    return conv_flop_count(x_shape, w_shape, out_shape)


def flop_counter() -> FlopCounterMode:
    """PyTorch's flop counter, also counting the fused oneDNN conv of dicc.models.fast_matching."""
    mapping = {}
    if hasattr(torch.ops.mkldnn, "_convolution_pointwise"):
        mapping[torch.ops.mkldnn._convolution_pointwise] = _mkldnn_conv_flop
    return FlopCounterMode(display=False, custom_mapping=mapping)


@torch.no_grad()
def forward_flops(loaded: LoadedModel, size: tuple[int, int] = SIZE, seed: int = 0) -> int:
    """FLOPs of one call of ``loaded`` (built for its range) on a random (1, 3, H, W) pair
    of ``size`` in [0, 1] on its device, as :func:`flop_counter` counts them."""
    generator = torch.Generator().manual_seed(seed)
    left, right = (torch.rand(1, 3, *size, generator=generator).to(loaded.device)
                   for _ in range(2))
    with flop_counter() as counter:
        loaded(left, right)
    return counter.get_total_flops()
