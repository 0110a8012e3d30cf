"""Per-view camera differences: each view gets its own exposure, gamma, vignetting, blur
and sensor noise, drawn from the frame's generator, as two real cameras (or one camera at two
moments) differ. ``strength`` in (0, 1] scales every effect; at strength 1 the views differ by
up to +-25 % exposure, gamma 0.7-1.4, 35 % corner fall-off, 1.2 px blur and shot noise of
about 3 grey levels at mid-grey plus 2 levels of read noise.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

MAX_EXPOSURE = 0.25   # relative gain change
MAX_GAMMA = 0.35      # log-gamma spread: gamma in [exp(-0.35), exp(0.35)] ~ [0.70, 1.42]
MAX_VIGNETTE = 0.35   # relative darkening at the far corner
MAX_BLUR = 1.2        # Gaussian sigma, pixels
SHOT_GAIN = 0.08      # shot-noise variance per grey level (Poisson-like: var = gain * value)
MAX_READ = 2.0        # read-noise sigma, grey levels


def camera(value: np.ndarray, hole: np.ndarray, strength: float,
           rng: np.random.Generator) -> np.ndarray:
    """One view through a random camera: (H, W) float32 grey levels (0..255, 0 at holes) ->
    (H, W) float32, holes left to the caller (they are set to 0 after quantising)."""
    h, w = value.shape
    known = (~hole).astype(np.float32)
    gain = 1.0 + strength * MAX_EXPOSURE * rng.uniform(-1, 1)
    gamma = math.exp(strength * MAX_GAMMA * rng.uniform(-1, 1))
    out = 255.0 * gain * _gamma_curve(value, np.float32(gamma))
    # Vignetting about a centre near the middle: 1 - k r^2, r = 1 at the farthest corner.
    cy, cx = h * rng.uniform(0.4, 0.6), w * rng.uniform(0.4, 0.6)
    y = (np.arange(h, dtype=np.float32)[:, None] + 0.5 - cy) / max(cy, h - cy)
    x = (np.arange(w, dtype=np.float32)[None, :] + 0.5 - cx) / max(cx, w - cx)
    out *= 1.0 - strength * MAX_VIGNETTE * rng.uniform(0, 1) * (x * x + y * y) / 2
    sigma = strength * MAX_BLUR * rng.uniform(0, 1)
    if sigma > 0.05:
        # Normalised by the blurred support, so that black holes do not darken their edges.
        weight = cv2.GaussianBlur(known, (0, 0), sigma)
        out = cv2.GaussianBlur(out * known, (0, 0), sigma) / np.maximum(weight, 1e-3)
    read = strength * MAX_READ * rng.uniform(0, 1)
    variance = strength * SHOT_GAIN * np.maximum(out, 0) + read * read
    out = out + np.sqrt(variance) * rng.standard_normal((h, w), dtype=np.float32)
    return out.astype(np.float32)


@njit(cache=True, nogil=True)
def _gamma_curve(value: np.ndarray, gamma: np.float32) -> np.ndarray:
    """(clip(value, 0, 255) / 255) ** gamma per pixel: (H, W) float32 -> (H, W) float32.

    libm's powf, pixel by pixel, because numpy's float32 power takes another path on AVX-512
    CPUs (SVML) than on AVX2 ones (libm's powf), and their last bits differ: rounded to grey
    levels, a few pixels of a frame changed with the machine that made it (so did numpy's exp,
    hence math.exp above). The same seed now gives the same frames on AVX2 and AVX-512
    machines (OpenCV's blur still differs without AVX2: README)."""
    out = np.empty_like(value)
    for i in range(value.shape[0]):
        for j in range(value.shape[1]):
            level = min(max(value[i, j], np.float32(0)), np.float32(255))
            out[i, j] = math.pow(level / np.float32(255), gamma)
    return out
