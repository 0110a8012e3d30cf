"""Bootstrap intervals over frames: coverage on synthetic data, shrinking with more frames,
pooling by pixel counts, paired comparisons that find a known difference and none between
identical models, the mean corruption error, and an interval read back from its JSON form."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dicc.evaluation.scoring.statistics import (
    BETTER,
    FEW,
    NO_VALUE,
    SAME,
    WORSE,
    Interval,
    compare,
    compare_mce,
    mce_interval,
    mean_interval,
    pooled_interval,
)
from dicc.files import jsonable


def test_the_interval_of_a_mean_covers_the_truth_about_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    trials, hits = 400, 0
    for trial in range(trials):
        interval = mean_interval(rng.normal(5.0, 2.0, size=40), seed=trial)
        hits += interval.low <= 5.0 <= interval.high
    # Binomial sd over 400 trials is ~1.1 %; the percentile bootstrap undercovers slightly.
    assert 0.90 <= hits / trials <= 0.985


def test_the_interval_shrinks_with_more_frames():
    rng = np.random.default_rng(2)
    few, many = mean_interval(rng.normal(0, 1, 10)), mean_interval(rng.normal(0, 1, 250))
    # Width falls as 1 / sqrt(frames): 5x here.
    assert (many.high - many.low) < 0.4 * (few.high - few.low)
    assert few.low < few.estimate < few.high and many.frames == 250


def test_pooled_metrics_weight_frames_by_their_pixels_and_resample_them_together():
    values, pixels = [10.0, 50.0, 20.0, 99.0], [100, 300, 100, 0]
    interval = pooled_interval(values, pixels)
    # The frame without scored pixels counts for nothing; the others by their pixels.
    assert interval.estimate == pytest.approx((1000 + 15000 + 2000) / 500)
    assert interval.frames == 3 and 10.0 <= interval.low < interval.estimate < interval.high <= 50
    # Equal values: every resample pools to the same number.
    flat = pooled_interval([7.0] * 5, [1, 2, 3, 4, 5])
    assert flat.low == flat.high == pytest.approx(7.0)


def test_a_known_difference_is_found_on_paired_frames_and_its_sign_named():
    rng = np.random.default_rng(3)
    difficulty = rng.gamma(2.0, 5.0, size=30)  # frames differ far more than the models do
    a = difficulty + rng.normal(0, 0.2, 30)
    b = difficulty + 1.0 + rng.normal(0, 0.2, 30)
    result = compare(a, b)
    assert result.verdict == BETTER and result.difference.high < 0
    assert result.difference.low < -1.0 < result.difference.high
    assert compare(b, a).verdict == WORSE
    # Unpaired, the two means' intervals overlap: the pairing is what finds the difference.
    ia, ib = mean_interval(a), mean_interval(b)
    assert ia.high > ib.low


def test_identical_models_give_no_difference():
    values = np.random.default_rng(4).normal(3.0, 1.0, 20)
    result = compare(values, values.copy(), pixels=np.full(20, 100))
    assert result.verdict == SAME
    assert result.difference.low == result.difference.high == 0.0
    with pytest.raises(ValueError, match="same frames"):
        compare(values, values[:5])


def test_nan_frames_are_left_out_and_one_frame_gives_no_interval():
    interval = mean_interval([1.0, float("nan"), 3.0])
    assert interval.frames == 2 and interval.estimate == 2.0
    assert mean_interval([4.0]).text() == "4.00"
    assert mean_interval([]).text() == "–"
    assert Interval(11.2, 9.8, 12.7, 5).text(1) == "11.2 [9.8, 12.7]"
    # A handful of frames: an interval but no verdict, however clear it looks.
    assert compare([1.0, 1.1, 0.9], [5.0, 5.1, 4.9]).verdict == FEW


def test_an_interval_is_read_back_from_its_json_form():
    interval = mean_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    written = json.loads(json.dumps(jsonable({**interval.as_dict(), "views": "both"})))
    assert Interval.from_json(written) == interval  # other keys (an mCE entry's) ignored
    # No entry, or a null estimate (NaN as write_json writes it): no interval.
    assert Interval.from_json(None) is None and Interval.from_json({}) is None
    assert Interval.from_json(jsonable(NO_VALUE.as_dict())) is None
    bounds = Interval.from_json({"estimate": 2.0, "low": None, "high": None, "frames": 1})
    assert bounds.estimate == 2.0 and math.isnan(bounds.low) and math.isnan(bounds.high)
    assert bounds.text() == "2.00"


def test_the_mean_corruption_error_is_relative_to_the_reference():
    rng = np.random.default_rng(5)
    corruptions, severities, frames = 3, 2, 12
    reference = rng.uniform(10, 30, (corruptions, severities, frames))
    pixels = np.full(reference.shape, 1000)
    same = mce_interval(reference, pixels, reference, pixels)
    assert same.estimate == pytest.approx(1.0) and same.low == pytest.approx(1.0)
    half = mce_interval(reference / 2, pixels, reference, pixels)
    assert half.estimate == pytest.approx(0.5)
    # Per corruption: sum over severities, then the ratio, then the mean over corruptions.
    mixed = reference.copy()
    mixed[0] *= 3
    assert mce_interval(mixed, pixels, reference, pixels).estimate == pytest.approx(5 / 3)
    noisy = mce_interval(reference * rng.uniform(0.5, 1.5, reference.shape), pixels, reference,
                         pixels)
    assert noisy.low < noisy.estimate < noisy.high
    assert compare_mce((half_errors := reference / 2, pixels), (reference, pixels),
                       (reference, pixels)).verdict == BETTER
    assert compare_mce((half_errors, pixels), (half_errors, pixels),
                       (reference, pixels)).verdict == SAME
