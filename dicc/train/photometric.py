"""The self-supervised loss of ``dicc adapt``: the right view warped into the left by the
predicted disparity, compared with the left (Monodepth / MADNet), plus edge-aware smoothness.

    L = mean over in-view pixels of [0.85 * (1 - SSIM) / 2 + 0.15 * |I_l - I_r->l|]
        + smoothness * (|dx d*| exp(-|dx I_l|) + |dy d*| exp(-|dy I_l|)), d* = d / mean(d)

Disparity follows the project's convention: left (y, x) matches right (y, x - d), d >= 0 in
pixels. SSIM is computed over 3x3 windows (reflected at the image border, as Monodepth does).
A pixel is scored only when its match and those of its 3x3 neighbours fall inside the right
image: elsewhere the warp reads the clamped border column, which is no evidence for or
against the disparity there, and would pull the estimate towards the image edge.
Ground truth is never read.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

SSIM_WEIGHT = 0.85  # Monodepth's mix of (1 - SSIM) / 2 and L1
SSIM_C1 = 0.01**2  # SSIM's stabilising constants for images in [0, 1]
SSIM_C2 = 0.03**2


def warp_right_to_left(right: Tensor, disp: Tensor) -> tuple[Tensor, Tensor]:
    """The right view resampled at the left view's matches, and where those lie in view.

    `right` (B, C, H, W); `disp` (B, H, W) left-view disparity in pixels. Returns the warped
    image (B, C, H, W), right[y, x - d] sampled bilinearly (differentiable in `disp`), and a
    (B, H, W) bool mask of the pixels whose match x - d lies within [0, W - 1].
    """
    batch, _, height, width = right.shape
    xs = torch.arange(width, device=disp.device, dtype=disp.dtype).view(1, 1, width)
    ys = torch.arange(height, device=disp.device, dtype=disp.dtype).view(1, height, 1)
    x_match = xs - disp
    # align_corners=True: -1 and 1 are the centres of the first and last pixels.
    grid = torch.stack([2 * x_match / max(width - 1, 1) - 1,
                        (2 * ys / max(height - 1, 1) - 1).expand(batch, height, width)], dim=-1)
    warped = F.grid_sample(right, grid.to(right.dtype), mode="bilinear",
                           padding_mode="border", align_corners=True)
    in_view = (x_match >= 0) & (x_match <= width - 1)
    return warped, in_view


def ssim(x: Tensor, y: Tensor) -> Tensor:
    """Structural similarity of 3x3 windows, (B, C, H, W) images in [0, 1] -> (B, C, H, W)
    in [-1, 1] (1: identical windows)."""
    x, y = (F.pad(t, (1, 1, 1, 1), mode="reflect") for t in (x, y))
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    cov = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
    denominator = (mu_x**2 + mu_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return numerator / denominator


def photometric_error(target: Tensor, warped: Tensor) -> Tensor:
    """Per-pixel 0.85 * (1 - SSIM) / 2 + 0.15 * L1, averaged over channels: (B, C, H, W)
    images in [0, 1] -> (B, H, W), 0 where they agree, at most 1."""
    dissimilarity = ((1 - ssim(target, warped)) / 2).clamp(0, 1)
    l1 = (target - warped).abs()
    return (SSIM_WEIGHT * dissimilarity + (1 - SSIM_WEIGHT) * l1).mean(dim=1)


def window_in_view(in_view: Tensor) -> Tensor:
    """(B, H, W) bool: pixels whose whole 3x3 window (the SSIM's) is in view."""
    outside = (~in_view).float()[:, None]
    return F.max_pool2d(outside, 3, 1, padding=1)[:, 0] == 0


def smoothness(disp: Tensor, image: Tensor) -> Tensor:
    """Edge-aware first-order smoothness (scalar): |gradient| of the disparity normalised by
    its per-image mean (so the term does not shrink with the disparity's scale), weighted by
    exp(-|gradient of `image`|) so that depth edges may sit on image edges. `disp` (B, H, W)
    pixels, `image` (B, C, H, W) in [0, 1]."""
    scaled = disp / disp.mean(dim=(1, 2), keepdim=True).clamp(min=1e-6)
    grad_x = (scaled[:, :, 1:] - scaled[:, :, :-1]).abs()
    grad_y = (scaled[:, 1:] - scaled[:, :-1]).abs()
    edge_x = (image[..., 1:] - image[..., :-1]).abs().mean(dim=1)
    edge_y = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(dim=1)
    return (grad_x * torch.exp(-edge_x)).mean() + (grad_y * torch.exp(-edge_y)).mean()


def photometric_loss(left: Tensor, right: Tensor, disp: Tensor,
                     smoothness_weight: float = 1e-3) -> tuple[Tensor, dict[str, float]]:
    """The loss of the module docstring (scalar, float32) and its parts for logging.

    `left`, `right` (B, 3, H, W) in [0, 1]; `disp` (B, H, W) left-view disparity in pixels,
    the model's prediction. Parts: ``loss``, ``photometric`` (mean error over scored pixels),
    ``smoothness`` (unweighted) and ``in_view`` (the scored fraction of pixels). With no
    pixel in view the photometric part is 0, still attached to the graph.
    """
    disp = disp.float()
    left, right = left.float(), right.float()
    warped, in_view = warp_right_to_left(right, disp)
    scored = window_in_view(in_view)
    error = photometric_error(left, warped)
    if bool(scored.any()):
        photometric = error[scored].mean()
    else:
        photometric = error.sum() * 0.0
    smooth = smoothness(disp, left)
    total = photometric + smoothness_weight * smooth
    parts = {"loss": float(total.detach()), "photometric": float(photometric.detach()),
             "smoothness": float(smooth.detach()), "in_view": float(scored.float().mean())}
    return total, parts
