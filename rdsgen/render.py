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

Speed: each per-subsample pass is one compiled loop over a layer's bounding box; the one
inverse mapping per layer and view is a compiled merge of two sorted sequences. The
subsample weights travel as a tuple (see subsample_weights), so the loops over the S
subsamples of a pixel are compiled for the S at hand and unroll.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from rdsgen.scene import Layer, Scene

LEFT, RIGHT = 1, -1  # sign of the half-disparity shift: view x = cyclopean x + sign * d/2
# The per-subsample passes are compiled loops (numba), one pass each where numpy needed a
# chain of whole-frame temporaries. Their float32 arithmetic is numpy's, operation for
# operation, so frames stay bit-identical; compiled code is cached on disk after first use.
_jit = njit(cache=True, nogil=True)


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
    (0 at holes); disp: float32 pixels; hole, occ: bool; channels: name -> float32, each
    texture channel rendered as the intensity is (see render_channel)."""

    mean: np.ndarray
    disp: np.ndarray
    hole: np.ndarray
    occ: np.ndarray
    channels: dict[str, np.ndarray] = field(default_factory=dict)


def render_views(scene: Scene, texture_left: np.ndarray, texture_right: np.ndarray,
                 channels: dict[str, np.ndarray] | None = None, cover_hidden: bool = False
                 ) -> tuple[ViewPixels, ViewPixels]:
    """Both views of the scene at pixel resolution. Textures: (n_layers, H, Wc) uint8;
    `channels` (name -> (H, Wc) float32, one value per cyclopean pixel of every layer) are
    rendered into the left view only; `cover_hidden`: see render_samples."""
    left, right = render_samples(scene, texture_left, texture_right, cover_hidden)
    return to_pixels(left, scene, channels), to_pixels(right, scene)


def render_samples(scene: Scene, texture_left: np.ndarray, texture_right: np.ndarray,
                   cover_hidden: bool = False) -> tuple[ViewSamples, ViewSamples]:
    """Z-buffer both views at subsample resolution; see the module docstring.
    `cover_hidden`: texture also reaches the surface points hidden in the cyclopean view
    (their layer's texture there), so that the views have no holes."""
    _check_background(scene)
    top = _cyclopean_top(scene)
    seen = [_zbuffer(scene, LEFT), _zbuffer(scene, RIGHT)]
    views = []
    for (layer, xc, disp), (other, _, _), sign, texture in (
            (seen[0], seen[1], LEFT, texture_left), (seen[1], seen[0], RIGHT, texture_right)):
        textured, value, occluded = _visibility(
            layer, xc, disp, other, top, texture, np.float32(scene.x0),
            subsample_weights(scene.supersample), np.float32(-sign * scene.supersample),
            cover_hidden)
        views.append(ViewSamples(layer, xc, disp, textured, value, occluded))
    return views[0], views[1]


def subsample_weights(s: int) -> tuple[np.float32, ...]:
    """The S subsample centres (i + 0.5)/S of a pixel, float32. A tuple, not an array: numba
    compiles (and caches) one version of a loop per tuple length, in which the S is a
    constant, so the loops over a pixel's subsamples unroll and an index divided by S is a
    shift (measured, S = 4: the box filter 3.8x, the background's z-buffer 1.6x faster)."""
    return tuple(((np.arange(s) + 0.5) / s).astype(np.float32))


# An empty support mask: the layer covers its whole box (the background).
FULL = np.ones((0, 0), np.bool_)


def _check_background(scene: Scene) -> None:
    """The z-buffers start unfilled: layer 0 must be an unmasked layer over the whole
    cyclopean grid (whether it also covers each view is checked as it is projected)."""
    back = scene.layers[0]
    if back.mask is not None or (back.y0, back.y1, back.j0, back.j1) != (
            0, scene.height, 0, scene.cyc_width):
        raise ValueError("the background layer must cover the whole cyclopean view")


def _cyclopean_top(scene: Scene) -> np.ndarray:
    """(H, Wc*S) int8: index of the nearest layer at each cyclopean subsample."""
    weights = subsample_weights(scene.supersample)
    # No fill: the background (layer 0) covers every subsample and is drawn first.
    zbuf = np.empty((scene.height, scene.cyc_width * scene.supersample), np.float32)
    top = np.empty(zbuf.shape, np.int8)
    for k, layer in enumerate(scene.layers):
        _draw_top(layer.disp, FULL if layer.mask is None else layer.mask, weights, layer.y0,
                  layer.j0 * scene.supersample, k, zbuf, top)
    return top


@_jit
def _draw_top(disp: np.ndarray, mask: np.ndarray, weights: tuple, y0: int, c0: int,
              k: int, zbuf: np.ndarray, top: np.ndarray) -> None:
    """Layer k (disparity samples (R, N+1) at pixel boundaries, support (R, N*S) or FULL)
    takes the cyclopean subsamples of rows y0.., columns c0.. of zbuf/top where it is nearer;
    layer 0 (the background, first) takes all of them, so zbuf needs no fill. The
    disparity at subsample weight w is a + w (b - a), in float32, so that a constant step
    stays exact in binary floats."""
    s = len(weights)
    full = mask.size == 0
    for r in range(disp.shape[0]):
        z, t = zbuf[y0 + r, c0:], top[y0 + r, c0:]
        for i in range(disp.shape[1] - 1):
            a = np.float32(disp[r, i])
            step = np.float32(disp[r, i + 1] - disp[r, i])
            for j in range(s):
                m = i * s + j
                d = a + step * weights[j]
                if k == 0 or ((full or mask[r, m]) and d > z[m]):
                    z[m] = d
                    t[m] = k


def _invert(scene: Scene, layer: Layer, sign: int) -> tuple[int, int, np.ndarray] | None:
    """Cyclopean x of the layer point seen at each view pixel boundary of the layer's rows.

    Returns (i0, i1, xc) with xc (y1-y0, i1-i0+1) float64 for view x = i0..i1, or None when
    the layer projects outside the view. The map x -> x + sign*d(x)/2 is increasing (slopes
    are below 2), so it is inverted by linear interpolation (interp_rows). Positions outside
    a row's projected range are clamped to its end samples, which lie in the layer's empty
    margin (or outside the view).
    """
    xs = scene.x0 + np.arange(layer.j0, layer.j1 + 1, dtype=np.float64)
    p, lo, hi = _project(xs, layer.disp, 0.5 * sign)
    i0 = max(0, int(np.floor(lo)))
    i1 = min(scene.width, int(np.ceil(hi)))
    if i1 <= i0:
        return None
    # A power of two keeps the row offsets exact, so fronto-parallel layers invert exactly.
    big = float(2 ** math.ceil(math.log2(hi - lo + 4)))
    return i0, i1, interp_rows(p, xs, i0, i1 - i0 + 1, big)


@_jit
def _project(xs: np.ndarray, disp: np.ndarray, half_sign: float
             ) -> tuple[np.ndarray, float, float]:
    """(p, min p, max p): p = xs + half_sign * disp, (R, N) float64, the view x of each
    cyclopean sample xs (N,) with disparity disp (R, N), in one pass."""
    p = np.empty(disp.shape)
    lo, hi = np.inf, -np.inf
    for r in range(disp.shape[0]):
        for i in range(disp.shape[1]):
            v = xs[i] + half_sign * disp[r, i]
            p[r, i] = v
            lo, hi = min(lo, v), max(hi, v)
    return p, lo, hi


@_jit
def interp_rows(p: np.ndarray, xs: np.ndarray, q0: int, count: int, big: float) -> np.ndarray:
    """(R, count) float64: for each row r of the increasing samples p (R, N), the value at
    q0, q0+1, ... (clamped to the row's range) of the piecewise-linear map p[r] -> xs (N,).

    Bit for bit what the one np.interp call over all rows gives when row r is offset by
    r*big (the way this was first written): the same offsets, search and formula.
    """
    rows, n = p.shape
    out = np.empty((rows, count))
    for r in range(rows):
        offset = r * big
        lo, hi = p[r, 0], p[r, n - 1]
        j = 0
        for t in range(count):
            x = min(max(np.float64(q0 + t), lo), hi) + offset
            while j < n - 1 and p[r, j + 1] + offset <= x:
                j += 1
            if j == n - 1:
                out[r, t] = xs[n - 1]
                continue
            left, right = p[r, j] + offset, p[r, j + 1] + offset
            slope = (xs[j + 1] - xs[j]) / (right - left)
            out[r, t] = slope * (x - left) + xs[j]
    return out


def _zbuffer(scene: Scene, sign: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(layer int8, xc float32, disp float32), each (H, W*S), of the nearest surface seen
    at each subsample of the view with the given sign. The background covers every view
    subsample (the cyclopean plane is padded by max_disp/2)."""
    s, h, w = scene.supersample, scene.height, scene.width
    weights = subsample_weights(s)
    layer_id = np.empty((h, w * s), np.int8)
    xc = np.empty((h, w * s), np.float32)
    zbuf = np.empty((h, w * s), np.float32)  # no fill: layer 0 is drawn first, everywhere
    q_all = ((np.arange(w * s) + 0.5) / s).astype(np.float32)
    two_sign = np.float32(2 * sign)
    for k, layer in enumerate(scene.layers):
        inv = _invert(scene, layer, sign)
        if k == 0 and (inv is None or inv[:2] != (0, w)):
            raise ValueError("the background layer must cover the whole view")
        if inv is None:
            continue
        i0, i1, xb = inv
        _draw_view(xb, FULL if layer.mask is None else layer.mask, weights, q_all, two_sign,
                   np.float32(scene.x0 + layer.j0), layer.y0, i0 * s, k, zbuf, xc, layer_id)
    return layer_id, xc, zbuf


@_jit
def _draw_view(xb: np.ndarray, mask: np.ndarray, weights: tuple, q_all: np.ndarray,
               two_sign: np.float32, origin: np.float32, y0: int, c0: int, k: int,
               zbuf: np.ndarray, xc: np.ndarray, layer_id: np.ndarray) -> None:
    """Layer k, whose cyclopean x at the view's pixel boundaries is xb (R, N+1), takes the
    view subsamples of rows y0.., columns c0.. where its support (mask, (R, M) cyclopean
    subsamples from `origin`, or FULL) covers the point and it is nearer than zbuf (layer 0,
    the background drawn first, takes all of them: zbuf needs no fill). The
    cyclopean x at subsample weight w is a + w (b - a), in float32, as in _draw_top."""
    s = len(weights)
    full = mask.size == 0
    last = mask.shape[1] - 1
    scale = np.float32(s)
    q = q_all[c0:]
    for r in range(xb.shape[0]):
        z, xr, ids = zbuf[y0 + r, c0:], xc[y0 + r, c0:], layer_id[y0 + r, c0:]
        support = mask.ravel() if full else mask[r]
        for i in range(xb.shape[1] - 1):
            a = np.float32(xb[r, i])
            step = np.float32(xb[r, i + 1] - xb[r, i])
            for j in range(s):
                m = np.uint64(i * s + j)  # unsigned: see _visibility
                x = a + step * weights[j]
                d = (q[m] - x) * two_sign
                if not full:
                    cell = np.uint64(min(max(np.int32((x - origin) * scale), 0), last))
                    if not support[cell]:
                        continue
                if k == 0 or d > z[m]:
                    z[m] = d
                    xr[m] = x
                    ids[m] = k


@_jit
def _visibility(layer: np.ndarray, xc: np.ndarray, disp: np.ndarray, other_layer: np.ndarray,
                top: np.ndarray, texture: np.ndarray, x0: np.float32, weights: tuple,
                scale: np.float32, cover_hidden: bool
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(textured bool, value uint8, occluded bool), each (H, W*S), of the surface point seen
    at each view subsample (layer, cyclopean x xc, disparity disp), in one pass:

    - textured: the point is the nearest one in the cyclopean view (top, (H, Wc*S)), or any
      point with cover_hidden, and then value is its texture ((n_layers, H, Wc) uint8),
      else 0;
    - occluded: the other view sees another point at its position (hidden there), or its
      position lies outside the other view. The point at view x with disparity d sits at
      x - sign*d in the other view (scale is -sign*S, in subsamples); a layer's projection is
      one-to-one, so the same layer there means the same point.

    weights: subsample_weights(S), of which only the length S is used.
    """
    s = len(weights)
    h, n = layer.shape
    last = top.shape[1] - 1
    to_subsamples = np.float32(s)
    textured = np.empty((h, n), np.bool_)
    value = np.empty((h, n), np.uint8)
    occluded = np.empty((h, n), np.bool_)
    # Unsigned indices and layer ids: numba wraps a negative signed index around (a test and
    # an add per lookup); without them this loop takes a fifth less time (measured).
    layer, other_layer, top = layer.view(np.uint8), other_layer.view(np.uint8), top.view(np.uint8)
    width, per_texel = np.uint32(n), np.uint32(s)
    for y in range(h):
        ids, xs, ds, top_row, other = layer[y], xc[y], disp[y], top[y], other_layer[y]
        layer_texture = texture[:, y, :]
        seen, values, hidden = textured[y].view(np.uint8), value[y], occluded[y].view(np.uint8)
        for m in range(n):
            k = ids[m]
            at = np.uint32(min(max(np.int32((xs[m] - x0) * to_subsamples), 0), last))
            seen[m] = cover_hidden or top_row[at] == k
            values[m] = layer_texture[np.uint32(k), at // per_texel] if seen[m] else 0
            # A negative position wraps to a large unsigned one: both are outside the view.
            pos = np.uint32(np.int32(np.floor(ds[m] * scale + (np.float32(m) + np.float32(0.5)))))
            hidden[m] = pos >= width or other[pos] != k
    return textured, value, occluded


def to_pixels(view: ViewSamples, scene: Scene,
              channels: dict[str, np.ndarray] | None = None) -> ViewPixels:
    """Box-filter one view down to pixels, with each of `channels` (name -> (H, Wc)
    float32) rendered by render_channel."""
    weights = subsample_weights(scene.supersample)
    mean, hole, occ, disp, mixed = _box_filter(view.textured, view.value, view.occluded,
                                               view.layer, view.disp, weights)
    _majority(view.layer, view.disp, weights, disp, mixed)
    rendered = {name: render_channel(view, scene, channel)
                for name, channel in (channels or {}).items()}
    return ViewPixels(mean, disp, hole, occ, rendered)


def render_channel(view: ViewSamples, scene: Scene, channel: np.ndarray) -> np.ndarray:
    """(H, W) float32: a texture channel (H, Wc) float32, one value per cyclopean pixel,
    seen through the view as its texture is: each subsample reads the channel at the
    cyclopean pixel that _visibility reads the texture at, and a pixel is the mean over its
    textured subsamples (what its intensity averages); at a hole, where no texture shows,
    the mean over all its subsamples (the surface points it looks at), as disp holds."""
    return _channel(view.xc, view.textured, np.ascontiguousarray(channel, np.float32),
                    np.float32(scene.x0), subsample_weights(scene.supersample))


@_jit
def _channel(xc: np.ndarray, textured: np.ndarray, channel: np.ndarray, x0: np.float32,
             weights: tuple) -> np.ndarray:
    """render_channel's loop: xc, textured (H, W*S); channel (H, Wc); weights as in
    _visibility (only the length S is used)."""
    s = len(weights)
    h, w = xc.shape[0], xc.shape[1] // s
    last = channel.shape[1] * s - 1
    to_subsamples = np.float32(s)
    out = np.empty((h, w), np.float32)
    for y in range(h):
        for x in range(w):
            seen_total, all_total, count = 0.0, 0.0, 0
            for j in range(s):
                m = x * s + j
                at = min(max(np.int32((xc[y, m] - x0) * to_subsamples), 0), last)
                v = np.float64(channel[y, at // s])
                all_total += v
                if textured[y, m]:
                    seen_total += v
                    count += 1
            hole = 2 * count < s
            out[y, x] = np.float32(all_total / s if hole else seen_total / count)
    return out


@_jit
def _box_filter(textured: np.ndarray, value: np.ndarray, occluded: np.ndarray,
                layer: np.ndarray, disp: np.ndarray, weights: tuple):
    """Per pixel of (H, W*S) subsamples: mean float32 intensity of the textured subsamples
    (0 at holes), hole (fewer than half textured), occluded (at least half), the mean
    disparity of all S subsamples and whether they see more than one layer; each (H, W).
    weights: subsample_weights(S), of which only the length S is used."""
    s = len(weights)
    h, w = textured.shape[0], textured.shape[1] // s
    mean = np.zeros((h, w), np.float32)
    hole = np.empty((h, w), np.bool_)
    occ = np.empty((h, w), np.bool_)
    disp_mean = np.empty((h, w), np.float32)
    mixed = np.empty((h, w), np.bool_)
    # Bools read as bytes and 32-bit counters: measured 25 % faster than bool arithmetic.
    textured, occluded = textured.view(np.uint8), occluded.view(np.uint8)
    for y in range(h):
        seen, values, hidden_row, layers, disps = (textured[y], value[y], occluded[y],
                                                   layer[y], disp[y])
        for x in range(w):
            m = x * s
            count, total, hidden = np.int32(0), np.int32(0), np.int32(0)
            several, d = False, disps[m]
            for j in range(s):
                count += seen[m + j]
                total += values[m + j]
                hidden += hidden_row[m + j]
                several |= layers[m + j] != layers[m]
            for j in range(1, s):  # numpy's order: d0 + d1 + ... + d(S-1), in float32
                d += disps[m + j]
            hole[y, x] = 2 * count < s
            if not hole[y, x]:
                mean[y, x] = np.float32(np.float64(total) / np.float64(count))
            occ[y, x] = 2 * hidden >= s
            disp_mean[y, x] = d / np.float32(s)
            mixed[y, x] = several
    return mean, hole, occ, disp_mean, mixed


@_jit
def _majority(layer: np.ndarray, disp: np.ndarray, weights: tuple, out: np.ndarray,
              mixed: np.ndarray) -> None:
    """(H, W) float32 `out`, the mean disparity of all subsamples, becomes at each `mixed`
    pixel (it sees several layers) the mean disparity (subsamples (H, W*S)) of the layer that
    most of its subsamples see, the nearer one (larger mean) on a tie. numpy's arithmetic,
    as first written with it: float32 sums in subsample order, divided in float64, the
    count weighted by 1e6 to rank (disparities are far below 1e6). weights:
    subsample_weights(S), of which only the length S is used."""
    s = len(weights)
    for y in range(out.shape[0]):
        for x in range(out.shape[1]):
            if not mixed[y, x]:
                continue
            m0 = x * s
            best_key, best_mean = -np.inf, 0.0
            for i in range(s):
                count, total = 0, np.float32(0.0)
                for j in range(s):
                    if layer[y, m0 + j] == layer[y, m0 + i]:
                        count += 1
                        total += disp[y, m0 + j]
                mean = np.float64(total) / count
                key = count * 1e6 + mean
                if key > best_key:  # the first of equal keys, as argmax
                    best_key, best_mean = key, mean
            out[y, x] = np.float32(best_mean)
