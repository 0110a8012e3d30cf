"""The project's run of the installed matching suite: dicc-rds and SGBM must pass, the
left-only net and regression-photo are negative controls whose failures the suite asserts;
plus checks of the frames and the messages the suite is built on."""

import numpy as np
import pytest

from dicc.evaluation.matching_suite import (  # noqa: F401  (collected by pytest)
    ACCURACY_BAD3,
    DISPARITY_RANGES,
    PARAMS,
    _bad3,
    _check,
    frames,
    outputs,
    suite_frames,
    test_an_unmatchable_right_view_makes_accuracy_collapse,
    test_random_dots_are_matched,
    test_the_output_depends_on_the_right_view,
)
from dicc.evaluation.pytest_plugin import StereoCase


def test_the_frames_carry_the_three_right_views():
    frame = suite_frames()[0]
    left, right = frame.views["paired"]
    assert left.shape == (1, 3, PARAMS.height, PARAMS.width) and 0 <= left.min() <= left.max() <= 1
    anti = frame.views["anticorrelated"][1]
    assert np.allclose((anti + right).numpy(), 1.0)  # 255 - right, in [0, 1]
    unrelated = frame.views["uncorrelated"][1]
    assert frame.views["uncorrelated"][0] is left and not (unrelated == right).all()
    assert frame.scored.mean() > 0.5


def test_no_constant_guess_comes_near_the_accuracy_bound():
    # A context guesser that learnt where RDS backgrounds lie must not pass for a matcher.
    rds = suite_frames()
    for frame, (low, high) in zip(rds, DISPARITY_RANGES, strict=True):
        assert low <= frame.disp.min() and frame.disp.max() <= high
    best = min(_bad3([np.full(f.disp.shape, c, np.float32) for f in rds], rds)
               for c in np.arange(0.0, 48.0, 0.5))
    assert best > 2 * ACCURACY_BAD3, best


def test_a_failure_gives_the_figure_beside_the_bound_in_one_line():
    case = StereoCase("user:make", None, None)
    with pytest.raises(AssertionError) as failure:
        _check(case, "accuracy", False, "bad-3 61.0 % on random dots (bound: below 25 %)")
    assert str(failure.value).splitlines()[0] == \
        "user:make: accuracy property violated: bad-3 61.0 % on random dots (bound: below 25 %)"
    control = StereoCase("left-only", None, None, frozenset({"accuracy"}))
    with pytest.raises(AssertionError, match="negative control left-only: accuracy was expected"):
        _check(control, "accuracy", True, "bad-3 1.0 %")
