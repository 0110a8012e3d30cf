"""Confidence intervals over frames: percentile bootstrap of a metric's mean, of a metric
pooled over pixels, of a paired difference between two models, and of the mean corruption
error.

Frames are the unit of resampling: a frame's pixels are not independent (one scene, one
texture), so resampling pixels would give intervals far too narrow. Every function draws
:data:`RESAMPLES` resamples of the frame indices with a fixed seed (numpy, vectorised), so
that the same inputs give the same interval on every run, and two models scored on the same
frames are resampled alike (a paired comparison).

A metric pooled over pixels (the KITTI devkit's aggregation: the report's tables) is a
ratio of sums, sum_i(m_i * n_i) / sum_i(n_i) for per-frame metric m_i over n_i scored
pixels; its resample keeps each frame's pixel count with its metric.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

RESAMPLES = 2000
SEED = 0
LEVEL = 0.95
# The percentile bootstrap of a handful of frames is far too narrow (2 frames: 3 distinct
# resamples): no verdict below this many.
MIN_FRAMES = 5
BETTER, WORSE, SAME = "A better", "B better", "no difference at 95 %"
FEW = f"too few frames (< {MIN_FRAMES}) for a verdict"


@dataclass(frozen=True)
class Interval:
    """A point estimate with its percentile-bootstrap interval [low, high] over ``frames``
    frames (NaN everywhere when no frame had a finite value)."""

    estimate: float
    low: float
    high: float
    frames: int

    def text(self, digits: int = 2) -> str:
        """``"11.20 [9.80, 12.70]"``; ``"–"`` without a value; the bare estimate from one
        frame (no interval to give)."""
        if not math.isfinite(self.estimate):
            return "–"
        if self.frames < 2:
            return f"{self.estimate:.{digits}f}"
        return f"{self.estimate:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"

    def as_dict(self) -> dict[str, float | int]:
        return {"estimate": self.estimate, "low": self.low, "high": self.high,
                "frames": self.frames}

    @classmethod
    def from_json(cls, entry: Mapping[str, Any] | None) -> Interval | None:
        """The interval in ``entry``, :meth:`as_dict`'s keys as a JSON file holds them (other
        keys ignored: an mCE entry's model, views, reason); None without an entry or with a
        null estimate (no value), NaN for a null bound (:func:`dicc.files.write_json`
        writes NaN as null)."""
        if not entry or entry.get("estimate") is None:
            return None
        low, high = (math.nan if entry[k] is None else entry[k] for k in ("low", "high"))
        return cls(entry["estimate"], low, high, entry["frames"])


NO_VALUE = Interval(math.nan, math.nan, math.nan, 0)


@dataclass(frozen=True)
class Comparison:
    """Model A minus model B on the same frames: the interval of the difference and the
    verdict (:data:`BETTER`: A's error is lower at 95 %, :data:`WORSE`: B's, :data:`SAME`:
    the interval holds 0)."""

    difference: Interval
    verdict: str


def resample_indices(frames: int, resamples: int = RESAMPLES, seed: int = SEED) -> np.ndarray:
    """(resamples, frames) int array: each row ``frames`` indices drawn with replacement."""
    return np.random.default_rng(seed).integers(0, frames, size=(resamples, frames))


def replicate_interval(estimate: float, replicates: np.ndarray, frames: int,
                       level: float = LEVEL) -> Interval:
    """``estimate`` with the percentile interval of its bootstrap ``replicates`` (R,), one
    per resample of ``frames`` frames (:func:`resample_indices`): what every interval here
    ends with, and what a statistic computed elsewhere from the same resamples uses."""
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(replicates, [tail, 100 - tail])
    return Interval(float(estimate), float(low), float(high), frames)


def _finite(*arrays: Sequence[float]) -> tuple[np.ndarray, ...]:
    """The arrays as float64, keeping only the frames where every one is finite."""
    stacked = [np.asarray(a, dtype=np.float64) for a in arrays]
    keep = np.logical_and.reduce([np.isfinite(a) for a in stacked])
    return tuple(a[keep] for a in stacked)


def pooled(values: np.ndarray, pixels: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
    """sum(values * pixels) / sum(pixels) over the last axis, after picking the frames of
    ``index`` (..., frames) when given: per-frame metrics pooled over their pixels."""
    if index is not None:
        values, pixels = values[..., index], pixels[..., index]
    total = pixels.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (values * pixels).sum(axis=-1) / total


def mean_interval(values: Sequence[float], level: float = LEVEL, resamples: int = RESAMPLES,
                  seed: int = SEED) -> Interval:
    """The mean of per-frame ``values`` (NaN frames dropped) with its bootstrap interval."""
    (data,) = _finite(values)
    if data.size == 0:
        return NO_VALUE
    index = resample_indices(data.size, resamples, seed)
    return replicate_interval(data.mean(), data[index].mean(axis=1), data.size, level)


def pooled_interval(values: Sequence[float], pixels: Sequence[float], level: float = LEVEL,
                    resamples: int = RESAMPLES, seed: int = SEED) -> Interval:
    """Per-frame ``values`` pooled over their ``pixels`` (scored pixel counts), with the
    interval from resampling frames together with their pixel counts."""
    data, weights = _finite(values, pixels)
    keep = weights > 0
    data, weights = data[keep], weights[keep]
    if data.size == 0:
        return NO_VALUE
    index = resample_indices(data.size, resamples, seed)
    return replicate_interval(pooled(data, weights), pooled(data, weights, index), data.size, level)


def compare(a: Sequence[float], b: Sequence[float], pixels: Sequence[float] | None = None,
            level: float = LEVEL, resamples: int = RESAMPLES, seed: int = SEED) -> Comparison:
    """Model A against model B from their per-frame errors on the same frames (lower is
    better): the mean of A - B (pooled over ``pixels`` when given, which both models share on
    the same frames), its interval from resampling frames, and the verdict."""
    weights = np.ones(len(a)) if pixels is None else pixels
    if not len(a) == len(b) == len(weights):
        raise ValueError(f"a paired comparison needs the same frames: got {len(a)}, {len(b)} "
                         f"and {len(weights)} values")
    first, second, weights = _finite(a, b, weights)
    keep = weights > 0
    difference, weights = first[keep] - second[keep], weights[keep]
    if difference.size == 0:
        return Comparison(NO_VALUE, SAME)
    index = resample_indices(difference.size, resamples, seed)
    interval = replicate_interval(pooled(difference, weights),
                                  pooled(difference, weights, index), difference.size, level)
    return Comparison(interval, verdict(interval))


def verdict(difference: Interval) -> str:
    """Which of A and B has the lower error, from the interval of A - B: a side only when
    the interval excludes 0, and :data:`FEW` below :data:`MIN_FRAMES` frames."""
    if not math.isfinite(difference.low):
        return SAME
    if difference.frames < MIN_FRAMES:
        return FEW
    if difference.high < 0:
        return BETTER
    if difference.low > 0:
        return WORSE
    return SAME


def mce_replicates(errors: np.ndarray, pixels: np.ndarray, reference: np.ndarray,
                   reference_pixels: np.ndarray, index: np.ndarray | None) -> np.ndarray:
    """The mean corruption error (Hendrycks & Dietterich) of per-frame errors (C, S, N):
    C corruptions, S severities, N frames, scored on ``pixels`` (C, S, N), against the
    reference model's (C, S, N): per corruption, the sum over severities of the model's
    pooled error divided by the same sum of the reference's; the mean over corruptions.
    With ``index`` (R, N) one value per resample (R,), else a scalar array."""
    # pooled: (C, S) without index, (C, S, R) with it; severities are axis 1 either way.
    own = pooled(errors, pixels, index).sum(axis=1)
    ref = pooled(reference, reference_pixels, index).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (own / ref).mean(axis=0)


def mce_interval(errors: np.ndarray, pixels: np.ndarray, reference: np.ndarray,
                 reference_pixels: np.ndarray, level: float = LEVEL, resamples: int = RESAMPLES,
                 seed: int = SEED) -> Interval:
    """:func:`mce_replicates` as an interval: frames are resampled alike in every corruption
    and severity (and for the reference), since they are the same scenes corrupted."""
    frames = errors.shape[-1]
    if frames == 0:
        return NO_VALUE
    index = resample_indices(frames, resamples, seed)
    estimate = mce_replicates(errors, pixels, reference, reference_pixels, None)
    replicates = mce_replicates(errors, pixels, reference, reference_pixels, index)
    replicates = replicates[np.isfinite(replicates)]
    if replicates.size == 0:
        return NO_VALUE
    return replicate_interval(float(estimate), replicates, frames, level)


def compare_mce(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray],
                reference: tuple[np.ndarray, np.ndarray],
                reference_b: tuple[np.ndarray, np.ndarray] | None = None, level: float = LEVEL,
                resamples: int = RESAMPLES, seed: int = SEED) -> Comparison:
    """mCE of A minus mCE of B ((errors, pixels) of each, (C, S, N) on the same frames),
    with the interval from the same frame resamples for both. ``reference_b``: B's own
    reference (e.g. the reference under B's corrupted views); default ``reference``."""
    frames = a[0].shape[-1]
    if frames == 0:
        return Comparison(NO_VALUE, SAME)
    other = reference if reference_b is None else reference_b
    index = resample_indices(frames, resamples, seed)
    estimate = (mce_replicates(*a, *reference, None) - mce_replicates(*b, *other, None))
    replicates = (mce_replicates(*a, *reference, index) - mce_replicates(*b, *other, index))
    replicates = replicates[np.isfinite(replicates)]
    if replicates.size == 0:
        return Comparison(NO_VALUE, SAME)
    interval = replicate_interval(float(estimate), replicates, frames, level)
    return Comparison(interval, verdict(interval))
