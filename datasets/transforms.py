"""Training augmentation and evaluation padding, on :class:`~dicc.datasets.sample.Sample` dicts.

Random transforms draw from a generator seeded by ``(seed, epoch, sample index, transform)``:
a sample gets the same augmentation whichever DataLoader worker loads it, and a different one
each epoch once :meth:`set_epoch` (or ``StereoDataset.set_epoch``) is called.
"""

from __future__ import annotations

import zlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from dicc.datasets.errors import DatasetError
from dicc.datasets.sample import SPATIAL_KEYS, Sample

Range = tuple[float, float]


class SeededTransform(ABC):
    """Base of the random transforms: a per-sample generator from (seed, epoch, index)."""

    def __init__(self, seed: int = 0):
        if seed < 0:
            raise DatasetError(f"transform seeds are non-negative integers, got {seed}")
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def rng(self, sample: Sample) -> np.random.Generator:
        salt = zlib.crc32(type(self).__name__.encode())
        return np.random.default_rng([self.seed, self.epoch, int(sample["meta"]["index"]), salt])

    @abstractmethod
    def __call__(self, sample: Sample) -> Sample:
        """The transformed sample, drawn from :meth:`rng`."""


class Compose:
    """Apply transforms in order; ``set_epoch`` reaches every seeded one."""

    def __init__(self, transforms: Sequence[Callable[[Sample], Sample]]):
        self.transforms = list(transforms)

    def set_epoch(self, epoch: int) -> None:
        for transform in self.transforms:
            if hasattr(transform, "set_epoch"):
                transform.set_epoch(epoch)

    def __call__(self, sample: Sample) -> Sample:
        for transform in self.transforms:
            sample = transform(sample)
        return sample


class RandomCrop(SeededTransform):
    """Crop every (H, W) field to (height, width) at a random position (same for both views).

    ``multiple``: the size factor the model needs (e.g. 48 for the paper's 240 x 576 crops);
    a crop size that is not a multiple of it is refused up front.
    """

    def __init__(self, height: int, width: int, seed: int = 0, multiple: int = 1):
        super().__init__(seed)
        if height <= 0 or width <= 0:
            raise DatasetError(f"crop size must be positive, got {height}x{width}")
        if height % multiple or width % multiple:
            raise DatasetError(
                f"crop {height}x{width} is not a multiple of {multiple}; the model needs "
                f"sizes divisible by {multiple}"
            )
        self.height, self.width = int(height), int(width)

    def __call__(self, sample: Sample) -> Sample:
        full_h, full_w = sample["left"].shape[-2:]
        if self.height > full_h or self.width > full_w:
            raise DatasetError(
                f"crop {self.height}x{self.width} is larger than the image {full_h}x{full_w} "
                f"({sample['meta']['path']}); choose a smaller crop"
            )
        rng = self.rng(sample)
        top = int(rng.integers(0, full_h - self.height + 1))
        left = int(rng.integers(0, full_w - self.width + 1))
        window = (slice(top, top + self.height), slice(left, left + self.width))
        return _map_spatial(sample, lambda x: x[(..., *window)])


class PhotometricAugment(SeededTransform):
    """Brightness, contrast, gamma and Gaussian noise, drawn independently for each view.

    ``brightness``, ``contrast``, ``gamma``: ranges of multiplicative factors (1 = unchanged);
    ``noise``: the largest noise sigma (intensity units, images in [0, 1]).
    """

    def __init__(
        self,
        brightness: Range = (0.8, 1.2),
        contrast: Range = (0.8, 1.2),
        gamma: Range = (0.8, 1.2),
        noise: float = 0.02,
        seed: int = 0,
    ):
        super().__init__(seed)
        for label, (low, high) in (
            ("brightness", brightness),
            ("contrast", contrast),
            ("gamma", gamma),
        ):
            if not 0 < low <= high:
                raise DatasetError(
                    f"{label} range must satisfy 0 < low <= high, got ({low}, {high})"
                )
        if noise < 0:
            raise DatasetError(f"noise sigma must be >= 0, got {noise}")
        self.brightness, self.contrast, self.gamma, self.noise = brightness, contrast, gamma, noise

    def _augment(self, image: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        brightness = rng.uniform(*self.brightness)
        contrast = rng.uniform(*self.contrast)
        gamma = rng.uniform(*self.gamma)
        sigma = rng.uniform(0, self.noise)
        noise_seed = int(rng.integers(0, 2**62))
        out = image * brightness
        mean = out.mean()
        out = ((out - mean) * contrast + mean).clamp(0, 1) ** gamma
        if sigma > 0:
            generator = torch.Generator().manual_seed(noise_seed)
            out = out + sigma * torch.randn(out.shape, generator=generator, dtype=out.dtype)
        return out.clamp(0, 1)

    def __call__(self, sample: Sample) -> Sample:
        rng = self.rng(sample)
        out = dict(sample)
        out["left"] = self._augment(sample["left"], rng)
        out["right"] = self._augment(sample["right"], rng)
        return out


class VerticalJitter(SeededTransform):
    """Shift the right view vertically by up to ``max_shift`` pixels (sub-pixel, linear).

    Imitates imperfect rectification; the ground truth (of the left view) is unchanged.
    ``probability``: the chance that a sample is shifted at all.
    """

    def __init__(self, max_shift: float = 1.0, probability: float = 0.5, seed: int = 0):
        super().__init__(seed)
        if max_shift < 0 or not 0 <= probability <= 1:
            raise DatasetError(
                "vertical jitter needs max_shift >= 0 and 0 <= probability <= 1, "
                f"got {max_shift}, {probability}"
            )
        self.max_shift, self.probability = float(max_shift), float(probability)

    def __call__(self, sample: Sample) -> Sample:
        rng = self.rng(sample)
        apply = rng.random() < self.probability
        shift = rng.uniform(-self.max_shift, self.max_shift)
        if not apply or shift == 0:
            return sample
        out = dict(sample)
        out["right"] = shift_rows(sample["right"], shift)
        return out


def shift_rows(image: torch.Tensor, shift: float) -> torch.Tensor:
    """(C, H, W) -> (C, H, W) with out[y] = image[y + shift], linear between rows.

    Rows that fall outside the image repeat the edge row.
    """
    height = image.shape[-2]
    rows = (torch.arange(height, dtype=torch.float64) + shift).clamp(0, height - 1)
    below = rows.floor()
    frac = (rows - below).to(image.dtype)[:, None]
    above = (below + 1).clamp(max=height - 1)
    return image[..., below.long(), :] * (1 - frac) + image[..., above.long(), :] * frac


class Padding(NamedTuple):
    """Pixels added at each side by :func:`pad_to_multiple` (bottom and right only)."""

    top: int
    bottom: int
    left: int
    right: int


def pad_to_multiple(x, multiple: int):
    """Pad a Sample or a tensor (..., H, W) so that H and W are multiples of ``multiple``.

    Padding goes to the bottom and right, so pixel coordinates do not move. Images are padded
    by repeating the edge; ``disp`` with 0 and the masks with False. Returns
    ``(padded, padding)``; :func:`unpad` crops a prediction back with ``padding``.
    """
    if multiple < 1:
        raise DatasetError(f"padding multiple must be >= 1, got {multiple}")
    height, width = (x["left"] if isinstance(x, dict) else x).shape[-2:]
    padding = Padding(0, -height % multiple, 0, -width % multiple)
    if isinstance(x, dict):
        out = _map_spatial(x, lambda t: _pad(t, padding))
        return out, padding
    return _pad(x, padding), padding


def unpad(prediction, padding: Padding):
    """Crop a (..., H', W') tensor or array back to the size before :func:`pad_to_multiple`."""
    height, width = prediction.shape[-2:]
    return prediction[
        ..., padding.top : height - padding.bottom, padding.left : width - padding.right
    ]


def _pad(tensor: torch.Tensor, padding: Padding) -> torch.Tensor:
    sides = (padding.left, padding.right, padding.top, padding.bottom)
    if not any(sides):
        return tensor
    if tensor.is_floating_point() and tensor.dim() >= 3:
        # Replicate needs a batch or channel dimension in front of (H, W).
        flat = tensor.reshape(-1, *tensor.shape[-3:]) if tensor.dim() > 3 else tensor
        padded = F.pad(flat, sides, mode="replicate")
        return padded.reshape(*tensor.shape[:-2], *padded.shape[-2:])
    return F.pad(tensor, sides, mode="constant", value=0)


def _map_spatial(sample: Sample, function: Callable[[torch.Tensor], torch.Tensor]) -> Sample:
    out = dict(sample)
    for key in SPATIAL_KEYS:
        if key in out:
            out[key] = function(out[key])
    return out
