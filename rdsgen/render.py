"""Render a cyclopean scene into left and right views with occlusion and holes.

Model: surfaces are opaque layers (scene.py). Texture exists only where a layer is the
nearest surface in the cyclopean view (that is what the cyclopean image shows). Each view
pixel sees the nearest layer along its line of sight (z-buffer, larger d = nearer); where
that surface point is hidden in the cyclopean view, no texture reaches the pixel: a hole
(value 0), whose disparity is still that of the surface it sees. A pixel is occluded when
its surface point is hidden in, or falls outside, the other view.

Everything is computed on a horizontal supersampling grid (S subsamples per pixel, centres
at (i + 0.5)/S) and box-filtered down. Per pixel: the image is the mean of the textured
subsamples; the disparity is the mean over the subsamples of the pixel's majority surface
(ties go to the nearer one), so depth edges get no blended "flying" disparities; hole when
fewer than half the subsamples are textured; occluded when at least half are.

Speed: all work is whole-array numpy over a layer's bounding box; the one inverse mapping
per layer and view runs through a single np.interp call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rdsgen.scene import Layer, Scene

LEFT, RIGHT = 1, -1  # sign of the half-disparity shift: view x = cyclopean x + sign * d/2


@dataclass
class ViewSamples:
    """Per-subsample z-buffer result of one view, each (H, W*S).

    layer: int8 index of the visible layer; xc: float32 cyclopean x of the visible point;
    disp: float32 its disparity (pixels); textured: bool, the point is visible in the
    cyclopean view; value: uint8 its texture (0 where not textured); occluded: bool, the
    point is not visible in the other view.
    """

    layer: np.ndarray
    xc: np.ndarray
    disp: np.ndarray
    textured: np.ndarray
    value: np.ndarray
    occluded: np.ndarray


@dataclass
class ViewPixels:
    """Box-filtered view, each (H, W): mean: float32 intensity of the textured subsamples
    (0 at holes); disp: float32 pixels; hole, occ: bool."""

    mean: np.ndarray
    disp: np.ndarray
    hole: np.ndarray
    occ: np.ndarray


def render_views(scene: Scene, texture_left: np.ndarray,
                 texture_right: np.ndarray) -> tuple[ViewPixels, ViewPixels]:
    """Both views of the scene at pixel resolution. Textures: (n_layers, H, Wc) uint8."""
    left, right = render_samples(scene, texture_left, texture_right)
    return to_pixels(left, scene), to_pixels(right, scene)


def render_samples(scene: Scene, texture_left: np.ndarray,
                   texture_right: np.ndarray) -> tuple[ViewSamples, ViewSamples]:
    """Z-buffer both views at subsample resolution; see the module docstring."""
    top = _cyclopean_top(scene)
    top_flat = top.ravel()
    visible = _visible_texture(scene, top, texture_left).ravel()
    views = []
    for sign, texture in ((LEFT, texture_left), (RIGHT, texture_right)):
        if texture is not texture_left:
            visible = _visible_texture(scene, top, texture).ravel()
        layer, xc, disp = _zbuffer(scene, sign)
        # Flat index of the cyclopean subsample under each view subsample's surface point.
        at = ((xc - scene.x0) * scene.supersample).astype(np.int32)
        np.clip(at, 0, top.shape[1] - 1, out=at)
        at += _row_starts(scene.height, top.shape[1])
        textured = np.take(top_flat, at) == layer
        value = np.take(visible, at)
        value *= textured
        views.append([layer, xc, disp, textured, value])
    for view, other, sign in ((views[0], views[1], LEFT), (views[1], views[0], RIGHT)):
        view.append(_occluded(scene, view[0], view[2], other[0], sign))
    return ViewSamples(*views[0]), ViewSamples(*views[1])


def _row_starts(rows: int, row_length: int) -> np.ndarray:
    return (np.arange(rows, dtype=np.int32) * row_length)[:, None]


def _subsample_weights(s: int) -> np.ndarray:
    return ((np.arange(s) + 0.5) / s).astype(np.float32)


def _expand(samples: np.ndarray, s: int) -> np.ndarray:
    """Linear interpolation of (R, N+1) values at pixel boundaries to the (R, N*S) subsample
    centres. Written as a + w (b - a) so that a constant step stays exact in binary floats."""
    a = samples[:, :-1].astype(np.float32)
    step = (samples[:, 1:] - samples[:, :-1]).astype(np.float32)
    return (a[:, :, None] + step[:, :, None] * _subsample_weights(s)).reshape(len(samples), -1)


def _cyclopean_top(scene: Scene) -> np.ndarray:
    """(H, Wc*S) int8: index of the nearest layer at each cyclopean subsample."""
    s = scene.supersample
    background = scene.layers[0]
    zbuf = _expand(background.disp, s)
    top = np.zeros(zbuf.shape, np.int8)
    for k, layer in enumerate(scene.layers[1:], start=1):
        region = (slice(layer.y0, layer.y1), slice(layer.j0 * s, layer.j1 * s))
        d = _expand(layer.disp, s)
        nearer = d > zbuf[region]
        nearer &= layer.mask
        np.copyto(zbuf[region], d, where=nearer)
        np.copyto(top[region], k, where=nearer)
    return top


def _visible_texture(scene: Scene, top: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """(H, Wc*S) uint8: texture of the nearest layer at each cyclopean subsample."""
    h, wc = scene.height, scene.cyc_width
    col = np.arange(top.shape[1], dtype=np.int32) // scene.supersample
    flat = top.astype(np.int32)
    flat *= h
    flat += np.arange(h, dtype=np.int32)[:, None]
    flat *= wc
    flat += col
    return np.take(texture.ravel(), flat)


def _invert(scene: Scene, layer: Layer, sign: int) -> tuple[int, int, np.ndarray] | None:
    """Cyclopean x of the layer point seen at each view pixel boundary of the layer's rows.

    Returns (i0, i1, xc) with xc (y1-y0, i1-i0+1) float64 for view x = i0..i1, or None when
    the layer projects outside the view. The map x -> x + sign*d(x)/2 is increasing (slopes
    are below 2), so it is inverted by interpolation; all rows go through one np.interp call
    by offsetting row r by r*BIG. Positions outside a row's projected range are clamped to
    its end samples, which lie in the layer's empty margin (or outside the view).
    """
    xs = scene.x0 + np.arange(layer.j0, layer.j1 + 1, dtype=np.float64)
    p = xs + (0.5 * sign) * layer.disp
    i0 = max(0, int(np.floor(p.min())))
    i1 = min(scene.width, int(np.ceil(p.max())))
    if i1 <= i0:
        return None
    rows = len(p)
    # A power of two keeps the offsets exact, so fronto-parallel layers invert exactly.
    big = float(2 ** int(np.ceil(np.log2(p.max() - p.min() + 4))))
    offset = np.arange(rows, dtype=np.float64)[:, None] * big
    q = np.clip(np.arange(i0, i1 + 1, dtype=np.float64)[None, :], p[:, :1], p[:, -1:]) + offset
    xc = np.interp(q.ravel(), (p + offset).ravel(), np.broadcast_to(xs, p.shape).ravel())
    return i0, i1, xc.reshape(rows, -1)


def _zbuffer(scene: Scene, sign: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(layer int8, xc float32, disp float32), each (H, W*S), of the nearest surface seen
    at each subsample of the view with the given sign. The background covers every view
    subsample (the cyclopean plane is padded by max_disp/2)."""
    s, h, w = scene.supersample, scene.height, scene.width
    layer_id = np.zeros((h, w * s), np.int8)
    q_all = ((np.arange(w * s) + 0.5) / s).astype(np.float32)
    xc = zbuf = None
    for k, layer in enumerate(scene.layers):
        inv = _invert(scene, layer, sign)
        if inv is None:
            continue
        i0, i1, xb = inv
        xk = _expand(xb, s)
        dk = q_all[i0 * s: i1 * s] - xk
        dk *= 2 * sign
        if k == 0:
            if (i0, i1) != (0, w):
                raise ValueError("the background layer must cover the whole view")
            xc, zbuf = xk, dk
            continue
        region = (slice(layer.y0, layer.y1), slice(i0 * s, i1 * s))
        m = xk - (scene.x0 + layer.j0)
        m *= s
        cell = m.astype(np.int32)
        np.clip(cell, 0, layer.mask.shape[1] - 1, out=cell)
        cell += _row_starts(len(cell), layer.mask.shape[1])
        nearer = np.take(layer.mask.ravel(), cell)
        nearer &= dk > zbuf[region]
        np.copyto(zbuf[region], dk, where=nearer)
        np.copyto(xc[region], xk, where=nearer)
        np.copyto(layer_id[region], k, where=nearer)
    return layer_id, xc, zbuf


def _occluded(scene: Scene, layer: np.ndarray, disp: np.ndarray, other_layer: np.ndarray,
              sign: int) -> np.ndarray:
    """(H, W*S) bool: the surface point seen at each subsample is not the one the other view
    sees at its position (hidden there), or its position lies outside the other view.

    The point at view x with disparity d sits at x - sign*d in the other view; a layer's
    projection is one-to-one, so the same layer there means the same point.
    """
    n = scene.width * scene.supersample
    q = np.arange(n, dtype=np.float32) + 0.5
    pos = disp * (-sign * scene.supersample)
    pos += q
    pos = np.floor(pos, out=pos).astype(np.int32)
    outside = (pos < 0) | (pos >= n)
    np.clip(pos, 0, n - 1, out=pos)
    pos += _row_starts(scene.height, n)
    outside |= np.take(other_layer.ravel(), pos) != layer
    return outside


def _strided(a: np.ndarray, s: int) -> list[np.ndarray]:
    """The S subsample columns of each pixel as S (H, W) views (faster to add up than a
    reduction over a length-S axis)."""
    return [a[:, j::s] for j in range(s)]


def to_pixels(view: ViewSamples, scene: Scene) -> ViewPixels:
    """Box-filter one view down to pixels."""
    s = scene.supersample
    count = sum(t.astype(np.int16) for t in _strided(view.textured, s))
    hole = 2 * count < s
    total = sum(v.astype(np.int32) for v in _strided(view.value, s))
    mean = (total / np.maximum(count, 1)).astype(np.float32)
    mean[hole] = 0.0
    occ = 2 * sum(o.astype(np.int16) for o in _strided(view.occluded, s)) >= s
    return ViewPixels(mean, _majority_disp(view, s), hole, occ)


def _majority_disp(view: ViewSamples, s: int) -> np.ndarray:
    """(H, W) float32: mean disparity of each pixel's majority surface (ties: nearer)."""
    layers = _strided(view.layer, s)
    out = sum(_strided(view.disp, s)) / np.float32(s)
    mixed = np.zeros(out.shape, bool)
    for other in layers[1:]:
        mixed |= other != layers[0]
    if mixed.any():
        lm = np.stack([a[mixed] for a in layers], axis=1)  # (M, S)
        dm = np.stack([a[mixed] for a in _strided(view.disp, s)], axis=1)
        same = lm[:, :, None] == lm[:, None, :]  # (M, S, S): subsample j shares i's layer
        count = same.sum(axis=2)
        mean = (same * dm[:, None, :]).sum(axis=2) / count
        # Most subsamples first, then the nearer surface (disparities are far below 1e6).
        best = np.argmax(count * 1e6 + mean, axis=1)
        out[mixed] = mean[np.arange(len(best)), best]
    return out.astype(np.float32)
