"""Rectification and range checks on real texture, with each failure made on purpose."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dicc.evaluation import pair_checks


def _float(image: np.ndarray) -> np.ndarray:
    return image.transpose(2, 0, 1).astype(np.float32) / 255


def test_a_rectified_pair_passes(motorcycle_crop):
    left, right = motorcycle_crop
    stats = pair_checks.match_stats(_float(left), _float(right))
    assert stats.matches >= pair_checks.MIN_MATCHES
    assert stats.vertical_offset == pytest.approx(0, abs=0.5)
    assert 20 < stats.disparity_median < 64
    assert pair_checks.pair_warnings(stats, max_disp=96) == []


@pytest.mark.parametrize("shift", [-3, 4])
def test_a_vertical_offset_is_measured_and_flagged(motorcycle_crop, shift):
    left, right = motorcycle_crop
    moved = np.roll(right, shift, axis=0)  # right view content moves `shift` rows down
    stats = pair_checks.match_stats(_float(left), _float(moved))
    assert stats.vertical_offset == pytest.approx(-shift, abs=0.5)
    (warning,) = pair_checks.pair_warnings(stats, max_disp=96)
    where = "lower" if shift > 0 else "higher"
    assert f"{abs(shift)}.0 px {where} in the right view" in warning


def test_a_rotated_view_is_flagged(motorcycle_crop):
    left, right = motorcycle_crop
    height, width = right.shape[:2]
    turn = cv2.getRotationMatrix2D((width / 2, height / 2), 3.0, 1.0)
    stats = pair_checks.match_stats(_float(left), _float(cv2.warpAffine(right, turn,
                                                                        (width, height))))
    assert any("disagree on the row offset" in w for w in pair_checks.pair_warnings(stats, 96))


def test_swapped_views_and_a_too_small_range_are_flagged(motorcycle_crop):
    left, right = motorcycle_crop
    swapped = pair_checks.match_stats(_float(right), _float(left))
    assert "look swapped" in " ".join(pair_checks.pair_warnings(swapped, 96))
    stats = pair_checks.match_stats(_float(left), _float(right))
    (warning,) = pair_checks.pair_warnings(stats, max_disp=24)
    assert "beyond the maximum disparity 24 px: raise --max-disp" in warning


def test_a_textureless_pair_cannot_be_checked():
    blank = np.full((3, 100, 100), 0.5, np.float32)
    stats = pair_checks.match_stats(blank, blank)
    assert stats.matches == 0 and stats.vertical_offset is None
    (warning,) = pair_checks.pair_warnings(stats, 96)
    assert warning.startswith("only 0 feature matches")


def test_saturation_is_flagged_only_above_its_share():
    disp = np.full((100, 100), 10.0, np.float32)
    disp.flat[: int(pair_checks.SATURATION_SHARE * disp.size)] = 95.0  # exactly the share
    assert pair_checks.saturation_warning(disp, 100) is None
    disp.flat[: int(pair_checks.SATURATION_SHARE * disp.size) + 1] = 99.0
    assert "raise --max-disp" in pair_checks.saturation_warning(disp, 100)


@pytest.mark.parametrize("shape", [(3, 1, 1), (3, 1, 200), (3, 200, 1), (3, 40, 128)])
def test_views_too_small_for_features_are_not_matched(shape):
    views = np.random.default_rng(0).random(shape, dtype=np.float32)
    stats = pair_checks.match_stats(views, views)  # ORB's resize failed on a 1-pixel side
    assert stats.too_small and stats.matches == 0
    (warning,) = pair_checks.pair_warnings(stats, 96)
    assert warning.startswith(f"the views are under {pair_checks.MIN_SIDE} px a side")
