"""Checking, converting and padding stereo pairs before they enter a network.

Every model accepts float images (B, C, H, W) in [0, 1] of any size; C = 1 (grayscale, e.g.
ETH3D or random-dot stereograms) is replicated to three channels so one set of weights serves
both. Padding is bottom/right only, so pixel coordinates (and hence disparities) are unchanged
and cropping the outputs back is a plain slice.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

# Bicubic resampling can overshoot [0, 1] slightly; anything beyond this is a unit mistake.
RANGE_SLACK = 1e-3

# ImageNet statistics, as in the GA-Net training recipe that the paper follows.
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def check_pair(left: Tensor, right: Tensor, min_size: int, model: str) -> tuple[int, int]:
    """Validate a stereo pair; return its (H, W). Raises ValueError naming problem and fix."""
    for side, image in (("left", left), ("right", right)):
        if not isinstance(image, Tensor):
            raise ValueError(
                f"{side} image must be a torch.Tensor, got {type(image).__name__}: "
                "convert with torch.from_numpy(array)"
            )
        if image.dim() != 4:
            raise ValueError(
                f"{side} image must be (B, C, H, W), got shape {tuple(image.shape)}: "
                "add the missing dimensions, e.g. image[None] for a single (C, H, W) image"
            )
        if image.shape[1] not in (1, 3):
            raise ValueError(
                f"{side} image must have 1 or 3 channels, got {image.shape[1]}: "
                "drop an alpha channel, or pass channels second (B, C, H, W)"
            )
        if not image.is_floating_point():
            raise ValueError(
                f"{side} image must be floating point in [0, 1], got {image.dtype}: "
                "use image.float() / 255 for 8-bit images"
            )
    if left.shape != right.shape:
        raise ValueError(
            f"left and right images differ in shape, {tuple(left.shape)} vs "
            f"{tuple(right.shape)}: crop or resize both views of a rectified pair to one size"
        )
    height, width = left.shape[-2:]
    if height < min_size or width < min_size:
        raise ValueError(
            f"{model} needs images of at least {min_size}x{min_size} pixels, got "
            f"{height}x{width}: use a larger crop or upsample the pair"
        )
    if torch.compiler.is_exporting():
        # Value checks need data, and an exported graph (dicc export) has no Python to raise
        # with; the sizes stay symbolic.
        return height, width
    for side, image in (("left", left), ("right", right)):
        if not bool(torch.isfinite(image).all()):
            raise ValueError(f"{side} image contains NaN or inf: clean the input first")
        low, high = (value.item() for value in torch.aminmax(image))
        if low < -RANGE_SLACK or high > 1 + RANGE_SLACK:
            raise ValueError(
                f"{side} image values must lie in [0, 1], got [{low:.4g}, {high:.4g}]: "
                "divide 8-bit images by 255 and clamp resampled ones"
            )
    return int(height), int(width)


def as_rgb(image: Tensor) -> Tensor:
    """(B, 1 or 3, H, W) -> (B, 3, H, W); grayscale is replicated."""
    return image.expand(-1, 3, -1, -1) if image.shape[1] == 1 else image


def normalize(image: Tensor) -> Tensor:
    """(B, 3, H, W) in [0, 1] -> zero-mean, unit-variance channels (ImageNet statistics)."""
    mean = image.new_tensor(_MEAN).view(1, 3, 1, 1)
    std = image.new_tensor(_STD).view(1, 3, 1, 1)
    return (image - mean) / std


def pad_to_multiple(image: Tensor, multiple: int) -> Tensor:
    """Replicate-pad (B, C, H, W) at the bottom and right up to multiples of ``multiple``."""
    height, width = image.shape[-2:]
    pad_h = -height % multiple
    pad_w = -width % multiple
    # Under torch.export the sizes are symbolic: pad (maybe by zero) rather than branch.
    if not torch.compiler.is_exporting() and pad_h == 0 and pad_w == 0:
        return image
    return F.pad(image, (0, pad_w, 0, pad_h), mode="replicate")


def model_dtype(module: torch.nn.Module, fallback: torch.dtype) -> torch.dtype:
    """The dtype of a module's parameters (``fallback`` for parameter-free models)."""
    first = next(module.parameters(), None)
    return fallback if first is None else first.dtype
