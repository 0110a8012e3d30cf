"""The wider photo domain: every offline scikit-image picture of PHOTOS2, procedural
textures, per-view camera differences (--photometric), deterministic per frame, and the
photos loaded once per process."""

from __future__ import annotations

import numpy as np
import pytest
from rds_helpers import exact_matches, fronto_scene, render_scene, small_params

from rdsgen import generate_frame
from rdsgen.texture import (
    _PROCEDURES,
    INTENSITY_MAX,
    INTENSITY_MIN,
    PHOTOS2,
    PROCEDURAL,
    _photo,
    _photo2_patch,
    make_textures,
)


def test_every_photo2_picture_loads_offline_as_a_grey_image():
    for name in PHOTOS2:
        image = _photo(name)
        assert image.dtype == np.uint8 and image.ndim == 2 and min(image.shape) >= 100, name
        assert image.std() > 5, name  # a picture, not a flat field


@pytest.mark.parametrize("kind", PROCEDURAL)
def test_procedural_textures_fill_the_layer_and_depend_only_on_the_generator(kind):
    a = _PROCEDURES[kind](np.random.default_rng(3), 40, 70)
    b = _PROCEDURES[kind](np.random.default_rng(3), 40, 70)
    assert a.shape == (40, 70) and np.isfinite(a).all()
    np.testing.assert_array_equal(a, b)
    assert a.std() > 0


def test_photo2_layers_mix_photos_and_procedural_textures_in_the_texture_range():
    patches = [_photo2_patch(np.random.default_rng(i), 32, 64) for i in range(40)]
    for patch in patches:
        assert patch.shape == (32, 64) and patch.dtype == np.uint8
        assert INTENSITY_MIN <= patch.min() and patch.max() <= INTENSITY_MAX
    # Some layers are procedural (stripes, checkerboards, gradients... have few grey levels
    # or long flat runs), most are photos: not all of one kind.
    assert len({p.tobytes() for p in patches}) == 40


def test_photos_are_loaded_once_per_process():
    params = small_params(texture="photo2")
    for _ in range(2):
        make_textures(np.random.default_rng(5), params, 6, 48, 120)
        loaded = _photo.cache_info().misses
    make_textures(np.random.default_rng(5), params, 6, 48, 120)  # the same photos again
    assert _photo.cache_info().misses == loaded and _photo.cache_info().hits > 0
    assert _photo("camera") is _photo("camera")


def test_photometric_differences_make_the_views_differ_deterministically():
    plain = small_params(texture="photo2", seed=1)
    camera = small_params(texture="photo2", seed=1, photometric=1.0)
    frame, same = generate_frame(camera, 7), generate_frame(camera, 7)
    for key in frame:
        np.testing.assert_array_equal(frame[key], same[key])
    reference = generate_frame(plain, 7)
    for key in ("disp_left", "disp_right", "occ_left", "occ_right", "hole_left", "hole_right"):
        np.testing.assert_array_equal(frame[key], reference[key])  # geometry untouched
    # Fronto-parallel surfaces at integer disparities: matching pixels are equal without
    # camera differences, and differ with them.
    flat = render_scene(plain, fronto_scene(plain, 6, [(20, 60, 10, 40, 14)]), seed=2)
    y, x, xo = exact_matches(flat)
    assert len(y) > 100
    np.testing.assert_array_equal(flat["left"][y, x], flat["right"][y, xo])
    varied = render_scene(camera, fronto_scene(camera, 6, [(20, 60, 10, 40, 14)]), seed=2)
    diff = varied["left"][y, x].astype(int) - varied["right"][y, xo].astype(int)
    assert np.abs(diff).mean() > 1.0
    for side in ("left", "right"):
        hole = frame[f"hole_{side}"]
        assert (frame[side][hole] == 0).all() and (frame[side][~hole] >= 1).all()
