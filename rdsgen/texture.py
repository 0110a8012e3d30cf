"""Surface textures on the cyclopean grid: random dots, or patches of the photos that
scikit-image ships (offline), one texture per scene layer.

Intensities of textured points lie in [INTENSITY_MIN, INTENSITY_MAX]; 0 is reserved for holes
(view pixels that no textured point reaches), so a textured pixel is never 0.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from rdsgen.config import RDSParams

# The dark level sits well above 0 so that holes stay visibly black next to dark dots. It is
# odd, so that MIN + MAX is even and the anti-correlated view (MIN + MAX - v) of a box
# average rounds exactly like the average itself (round-half-even is symmetric about evens).
INTENSITY_MIN = 33
INTENSITY_MAX = 255
# Photos of textured natural scenes shipped inside scikit-image (no download needed).
PHOTOS = ("astronaut", "camera", "chelsea", "coffee", "rocket", "gravel", "brick", "grass",
          "hubble_deep_field", "immunohistochemistry", "coins", "moon")


def make_textures(rng: np.random.Generator, params: RDSParams, n_layers: int, height: int,
                  cyc_width: int) -> tuple[np.ndarray, np.ndarray]:
    """Left-view and right-view textures, each (n_layers, height, cyc_width) uint8.

    The right texture equals the left one except on texels flipped to their photographic
    negative (v -> MIN + MAX - v) with probability (1 - correlation) / 2: correlation 1 keeps
    everything, -1 flips everything, 0 gives uncorrelated binary dots. A texel is a dot cell
    in dots mode and one pixel in photo mode.
    """
    shape = (n_layers, height, cyc_width)
    if params.texture == "dots":
        left = _dots(rng, params, shape)
        cell = params.dot_size
    else:
        left = np.stack([_photo_patch(rng, height, cyc_width) for _ in range(n_layers)])
        cell = 1
    p_flip = (1.0 - params.correlation) / 2.0
    if p_flip == 0.0:
        return left, left
    flip = _cells(rng.random(_cell_grid(shape, cell)) < p_flip, cell, shape, rng)
    negative = (INTENSITY_MIN + INTENSITY_MAX - left.astype(np.int16)).astype(np.uint8)
    return left, np.where(flip, negative, left)


def _cell_grid(shape: tuple[int, int, int], cell: int) -> tuple[int, int, int]:
    # One spare cell per axis absorbs the random grid offset of _cells.
    return shape[0], shape[1] // cell + 2, shape[2] // cell + 2


def _cells(values: np.ndarray, cell: int, shape: tuple[int, int, int],
           rng: np.random.Generator) -> np.ndarray:
    """Blow (K, rows, cols) cell values up to `shape` with cell x cell blocks, the block grid
    shifted by a random offset per layer so that object edges cut dots at random places."""
    out = np.empty(shape, values.dtype)
    big = values.repeat(cell, axis=1).repeat(cell, axis=2)
    for k in range(shape[0]):
        oy, ox = rng.integers(0, cell, size=2)
        out[k] = big[k, oy: oy + shape[1], ox: ox + shape[2]]
    return out


def _dots(rng: np.random.Generator, params: RDSParams, shape: tuple[int, int, int]) -> np.ndarray:
    """Dot cells: with probability dot_density a dot of one of dot_levels - 1 levels above the
    ground, else the ground level. Binary dots (2 levels) are MAX on MIN."""
    grid = _cell_grid(shape, params.dot_size)
    steps = params.dot_levels - 1
    level = rng.integers(1, steps + 1, size=grid)
    level[rng.random(grid) >= params.dot_density] = 0
    lut = np.round(INTENSITY_MIN + (INTENSITY_MAX - INTENSITY_MIN) * np.arange(steps + 1) / steps)
    return _cells(lut.astype(np.uint8)[level], params.dot_size, shape, rng)


@functools.cache
def _photo(name: str) -> np.ndarray:
    """A scikit-image photo as grey uint8, loaded once per process."""
    # scikit-image's data module is slow to import: only for the photo texture
    from skimage import data

    image = getattr(data, name)()
    if image.ndim == 3:
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(image, dtype=np.uint8)


def _photo_patch(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A random crop of a random photo, rescaled 0.5x-2x, maybe mirrored, mapped to
    [INTENSITY_MIN, INTENSITY_MAX], shape (height, width) uint8."""
    image = _photo(PHOTOS[int(rng.integers(len(PHOTOS)))])
    ih, iw = image.shape
    # Zoom factor output/source: the crop must fit inside the photo.
    zoom = max(rng.uniform(0.5, 2.0), height / ih, width / iw)
    ch, cw = min(ih, round(height / zoom)), min(iw, round(width / zoom))
    y, x = int(rng.integers(0, ih - ch + 1)), int(rng.integers(0, iw - cw + 1))
    patch = cv2.resize(image[y: y + ch, x: x + cw], (width, height), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        patch = patch[:, ::-1]
    lut = np.round(INTENSITY_MIN + (INTENSITY_MAX - INTENSITY_MIN) * np.arange(256) / 255.0)
    return lut.astype(np.uint8)[patch]
