"""Random scenes in the cyclopean (middle) view: a background surface plus foreground objects.

Coordinates: the cyclopean plane has the rows of the frame and a horizontal axis x (pixels)
that extends ``pad`` pixels beyond both sides of the frame, so that every pixel of either
view sees some surface. Cyclopean column j covers x in [x0 + j, x0 + j + 1); subsample m
(at ``supersample`` per pixel) covers [x0 + m/S, x0 + (m+1)/S). Row y is centred at y + 0.5.

Each surface is an opaque layer with its own disparity field d(y, x) (pixels, larger =
nearer) and a support mask. A point at cyclopean x with disparity d projects to x + d/2 in
the left view and x - d/2 in the right view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from rdsgen.config import RDSParams

# Disparity bands as fractions of [min_disp, max_disp]: the background stays in the far part
# and objects in the near part, with a little overlap so that objects sometimes cut into
# the background (intersecting surfaces) instead of always floating in front of it.
BACKGROUND_BAND = (0.0, 0.4)
OBJECT_BAND = (0.3, 1.0)
# Empty columns kept around each object's support, so that a view position whose inverse
# projection falls off the layer's sample range lands on a "not covered" sample.
MARGIN = 2


@dataclass
class Layer:
    """One opaque surface over the cyclopean box rows [y0, y1) x columns [j0, j1).

    disp: (y1-y0, j1-j0+1) float64, disparity in pixels at x = x0 + j for j = j0..j1,
        linear in between (so one sample more than columns).
    mask: (y1-y0, (j1-j0)*S) bool support at subsample resolution, or None for full support.
    kind: a readable description, e.g. "ellipse/slanted".
    """

    kind: str
    y0: int
    y1: int
    j0: int
    j1: int
    disp: np.ndarray
    mask: np.ndarray | None


@dataclass
class Scene:
    """Layers in drawing order (background first) on the cyclopean grid of one frame."""

    height: int
    width: int
    supersample: int
    x0: int
    cyc_width: int
    layers: list[Layer]


def cyclopean_grid(params: RDSParams) -> tuple[int, int]:
    """(x0, Wc): x of cyclopean column 0 and the number of cyclopean columns. The pad of
    max_disp/2 + 2 px on each side covers the half-disparity shift of both views."""
    pad = math.ceil(params.max_disp / 2) + 2
    return -pad, params.width + 2 * pad


def make_scene(rng: np.random.Generator, params: RDSParams) -> Scene:
    """Draw a random background and ``min_objects..max_objects`` foreground objects."""
    x0, wc = cyclopean_grid(params)
    h, w, s = params.height, params.width, params.supersample
    span = params.max_disp - params.min_disp
    bands = [(params.min_disp + a * span, params.min_disp + b * span)
             for a, b in (BACKGROUND_BAND, OBJECT_BAND)]

    xs = x0 + np.arange(wc + 1, dtype=np.float64)
    ys = np.arange(h, dtype=np.float64) + 0.5
    bg_kind = rng.choice(["fronto", "slanted", "smooth"], p=[0.15, 0.45, 0.4])
    f = _background_field(rng, bg_kind, xs, ys, w, h)
    layers = [Layer(f"background/{bg_kind}", 0, h, 0, wc,
                    _fit(rng, f, *bands[0], params.max_slope), None)]

    n_objects = int(rng.integers(params.min_objects, params.max_objects + 1))
    for _ in range(n_objects):
        layer = _object(rng, params, x0, wc, bands[1])
        if layer is not None:
            layers.append(layer)
    return Scene(h, w, s, x0, wc, layers)


def _background_field(rng: np.random.Generator, kind: str, xs: np.ndarray, ys: np.ndarray,
                      w: int, h: int) -> np.ndarray:
    """Unscaled shape of the background disparity, (len(ys), len(xs))."""
    u = (xs[None, :] - w / 2) / (w / 2)
    v = (ys[:, None] - h / 2) / (h / 2)
    if kind == "fronto":
        return np.zeros((len(ys), len(xs)))
    angle = rng.uniform(0, 2 * np.pi)
    f = np.cos(angle) * u + np.sin(angle) * v
    if kind == "smooth":
        # A few long-wavelength undulations (0.3 to 1.5 frame sizes) on top of the slant,
        # cos(a(x) + b(y)) expanded into outer products to avoid a full-grid cosine.
        scale = max(w, h)
        for _ in range(3):
            k = 2 * np.pi / rng.uniform(0.3, 1.5)
            theta = rng.uniform(0, 2 * np.pi)
            a = k * np.cos(theta) * u[0] * (w / scale)
            b = k * np.sin(theta) * v[:, 0] * (h / scale) + rng.uniform(0, 2 * np.pi)
            _add_wave(f, rng.uniform(0.2, 0.6), np.cos(b), np.sin(b), np.cos(a), np.sin(a))
    return f


@njit(cache=True, nogil=True)
def _add_wave(f: np.ndarray, amp: float, cos_b: np.ndarray, sin_b: np.ndarray,
              cos_a: np.ndarray, sin_a: np.ndarray) -> None:
    """f (R, N) += amp * (outer(cos_b, cos_a) - outer(sin_b, sin_a)), in place: one pass with
    numpy's rounding (each product, then the difference, the scaling and the sum)."""
    for r in range(f.shape[0]):
        for i in range(f.shape[1]):
            f[r, i] = f[r, i] + amp * (cos_b[r] * cos_a[i] - sin_b[r] * sin_a[i])


def _fit(rng: np.random.Generator, f: np.ndarray, lo: float, hi: float,
         max_slope: float) -> np.ndarray:
    """Scale and offset the shape f into a disparity field inside [lo, hi] whose gradient
    between neighbouring samples stays below max_slope (pixels per pixel)."""
    f_min, f_max, gx, gy = _extent(f)
    limits = [np.inf]
    if f_max > f_min:
        limits.append((hi - lo) / (f_max - f_min))
    if max(gx, gy) > 0:
        limits.append(max_slope / max(gx, gy))
    amp = min(limits)
    amp = 0.0 if not np.isfinite(amp) else amp * rng.uniform(0.25, 1.0)
    offset = rng.uniform(lo - amp * f_min, hi - amp * f_max)
    return _scale_into(f, offset, amp, lo, hi)


@njit(cache=True, nogil=True)
def _extent(f: np.ndarray) -> tuple[float, float, float, float]:
    """(min, max, largest |step| along x, along y) of f (R, N), in one pass; a step is 0
    where f has a single column or row."""
    lo, hi, gx, gy = np.inf, -np.inf, 0.0, 0.0
    for r in range(f.shape[0]):
        for i in range(f.shape[1]):
            v = f[r, i]
            lo, hi = min(lo, v), max(hi, v)
            if i > 0:
                gx = max(gx, abs(v - f[r, i - 1]))
            if r > 0:
                gy = max(gy, abs(v - f[r - 1, i]))
    return lo, hi, gx, gy


@njit(cache=True, nogil=True)
def _scale_into(f: np.ndarray, offset: float, amp: float, lo: float, hi: float) -> np.ndarray:
    """offset + amp * f, clipped to [lo, hi] (float rounding of the two ends must not leave
    the requested range); (R, N) float64, one pass."""
    out = np.empty(f.shape)
    for r in range(f.shape[0]):
        for i in range(f.shape[1]):
            out[r, i] = min(max(offset + amp * f[r, i], lo), hi)
    return out


def _object(rng: np.random.Generator, params: RDSParams, x0: int, wc: int,
            band: tuple[float, float]) -> Layer | None:
    """A random rectangle, ellipse or polygon with a fronto-parallel, slanted or curved
    disparity field; None when it falls outside the cyclopean plane."""
    h, w, s = params.height, params.width, params.supersample
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    rx, ry = rng.uniform(0.05, 0.25) * w, rng.uniform(0.08, 0.35) * h
    shape = str(rng.choice(["rectangle", "ellipse", "polygon"]))
    pts = _outline(rng, shape, rx, ry)
    angle = rng.uniform(-0.6, 0.6) if rng.random() < 0.5 else 0.0
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    pts = pts @ rot.T + (cx, cy)

    j0 = max(0, math.floor(pts[:, 0].min() - x0) - MARGIN)
    j1 = min(wc, math.ceil(pts[:, 0].max() - x0) + MARGIN)
    y0 = max(0, math.floor(pts[:, 1].min()))
    y1 = min(h, math.ceil(pts[:, 1].max()) + 1)
    if j1 - j0 <= 2 * MARGIN + 1 or y1 <= y0:
        return None

    # cv2 puts pixel centres on integers: subsample m, row r are centred at m + 0.5, r + 0.5.
    canvas = np.zeros((y1 - y0, (j1 - j0) * s), np.uint8)
    cv_pts = np.stack([(pts[:, 0] - (x0 + j0)) * s - 0.5, pts[:, 1] - y0 - 0.5], axis=1)
    cv2.fillPoly(canvas, [np.round(cv_pts * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    mask = canvas.astype(bool)
    mask[:, : MARGIN * s] = False
    mask[:, -MARGIN * s:] = False
    if not mask.any():
        return None

    field_kind = str(rng.choice(["fronto", "slanted", "curved"]))
    xs = x0 + np.arange(j0, j1 + 1, dtype=np.float64)
    ys = np.arange(y0, y1, dtype=np.float64) + 0.5
    u = (xs[None, :] - cx) / rx
    v = (ys[:, None] - cy) / ry
    if field_kind == "fronto":
        f = np.zeros((len(ys), len(xs)))
    elif field_kind == "slanted":
        theta = rng.uniform(0, 2 * np.pi)
        f = np.cos(theta) * u + np.sin(theta) * v
    else:
        # Dome or bowl, a cylinder, or a saddle.
        a, b = [(1.0, 1.0), (1.0, 0.0), (0.0, 1.0), (1.0, -1.0)][int(rng.integers(4))]
        f = rng.choice([-1.0, 1.0]) * (a * u**2 + b * v**2)
    disp = _fit(rng, f, *band, params.max_slope)
    return Layer(f"{shape}/{field_kind}", y0, y1, j0, j1, disp, mask)


def _outline(rng: np.random.Generator, shape: str, rx: float, ry: float) -> np.ndarray:
    """(P, 2) outline vertices (x, y) around the origin with half sizes rx, ry."""
    if shape == "rectangle":
        return np.array([[-rx, -ry], [rx, -ry], [rx, ry], [-rx, ry]])
    if shape == "ellipse":
        t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        return np.stack([rx * np.cos(t), ry * np.sin(t)], axis=1)
    # Star-shaped polygon: sorted random angles, random radii.
    k = int(rng.integers(3, 9))
    t = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = rng.uniform(0.5, 1.0, k)
    return np.stack([rx * r * np.cos(t), ry * r * np.sin(t)], axis=1)
