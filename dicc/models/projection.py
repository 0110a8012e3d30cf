"""Projection layer (paper section 3.1): soft-argmin disparity and entropy of a cost volume.

p_d = softmax(-c_d) over the candidates; disparity = sum_d d * p_d; entropy = -sum_d p_d log p_d
(nats, between 0 for a one-hot distribution and log D' for a uniform one).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor


def project(
    cost: Tensor, candidates: Sequence[float] | Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Cost (B, S, h, w) -> (disparity (B, h, w) in candidate units, entropy (B, h, w) in nats).

    ``candidates`` are the shift values of the S slices (default 0..S-1).
    """
    log_p = F.log_softmax(-cost, dim=1)
    p = log_p.exp()
    if candidates is None:
        values = torch.arange(cost.shape[1], device=cost.device, dtype=cost.dtype)
    else:
        values = torch.as_tensor(candidates, device=cost.device, dtype=cost.dtype)
    disparity = (p * values.view(1, -1, 1, 1)).sum(dim=1)
    # p * log p -> 0 as p -> 0; log_softmax keeps log_p finite so no 0 * -inf appears.
    entropy = -(p * log_p).sum(dim=1)
    return disparity, entropy


def upsample(grid: Tensor, size: tuple[int, int], scale: float = 1.0) -> Tensor:
    """Bilinear (B, h, w) -> (B, *size), values multiplied by ``scale``.

    With align_corners=False a factor-3 upsampling puts cell j's value at pixel 3j + 1, the
    centre of the 3 pixels that the stride-3 Feature Net stem sees.
    """
    up = F.interpolate(grid.unsqueeze(1), size=size, mode="bilinear", align_corners=False)
    return up.squeeze(1) * scale
