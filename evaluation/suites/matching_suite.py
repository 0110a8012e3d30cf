"""Black-box matching suite: does a stereo network match pixels, or guess from context?

Run on the project's models (``pytest -m matching`` in this repository) or on your own:

    pytest --pyargs dicc.evaluation.suites.matching_suite -m matching --stereo-model pkg.mod:make

(any spec of :func:`dicc.hub.resolve.resolve_model`). It needs only ``forward``:
``net(left, right)`` with (1, 3, H, W) images in [0, 1] returning the (1, H, W) disparity in
px (or a dict with ``disp``). The network runs in a process of its own
(:mod:`dicc.evaluation.suites.model_host`).

On random-dot frames drawn fresh every run (:mod:`dicc.evaluation.suites.suite_frames`), where
only matching the two views finds the disparity, on the pixels that are neither holes nor
occluded: ``accuracy`` (bad-3 below :data:`ACCURACY_BAD3`), ``anticorrelated`` and
``uncorrelated`` (nothing matches a contrast-reversed or unrelated right view: bad-3 above
:data:`COLLAPSE_BAD3`), ``binocular`` (the unrelated right view changes the disparity by more
than :data:`BINOCULAR_CHANGE` px). On cue-conflict frames, whose left view's picture depicts
another scene: ``monocular_reliance`` (the index of dicc.evaluation.scoring.reliance below
:data:`RELIANCE_BOUND`). A property passes only when the whole 95 % bootstrap interval over
frames lies on the right side of its bound.

The properties, the causes a verdict names and the default models and controls:
docs/suites.md, "The matching suite".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from dicc.evaluation.scoring import statistics
from dicc.evaluation.scoring.reliance import reliance_index
from dicc.evaluation.suites.matching_figures import (
    bad3,
    by_condition,
    condition_pairs,
    mean_change,
)
from dicc.evaluation.suites.model_process import predict
from dicc.evaluation.suites.pytest_plugin import StereoCase, conclude, not_tested
from dicc.evaluation.suites.suite_frames import (
    CueFrame,
    Frame,
    FrameOptions,
    make_cue_frames,
    make_frames,
)

ACCURACY_BAD3 = 20.0  # percent, upper bound
COLLAPSE_BAD3 = 40.0  # percent, lower bound
BINOCULAR_CHANGE = 2.0  # pixels, lower bound on the mean |disparity change|
# Upper bound on the monocular-reliance index b / (|a| + |b|): below it the picture's
# disparity weighs less in the output than the matched one (b < |a|).
RELIANCE_BOUND = 0.5
# A rescaled or negated output is named as the likely cause when undoing it would pass.
SCALE_TOLERANCE = 0.15


@dataclass(frozen=True)
class Outputs:
    """The model's (H, W) disparity on every frame per condition, or why there is none
    (``untestable``: the model cannot take the frames)."""

    disps: dict[str, list[np.ndarray]]
    untestable: str | None = None


@pytest.fixture(scope="session")
def frames(frame_options: FrameOptions) -> list[Frame]:
    return make_frames(frame_options)


@pytest.fixture(scope="session")
def outputs(matching_case: StereoCase, frames: list[Frame], frame_options: FrameOptions
            ) -> Outputs:
    """Computed once per model (pytest groups the tests of one session-scoped parameter)."""
    why = matching_case.untestable_on(frame_options)
    if why:
        return Outputs({}, why)
    disps = matching_case.call(predict, condition_pairs(frames),
                               what="predicting the matching suite's frames")
    return Outputs(by_condition(disps, len(frames)))


def likely_cause(disps: list[np.ndarray], frames: list[Frame]) -> str:
    """What an accuracy failure's figures point to, or ``""``: the disparity negated or
    scaled (undoing it would pass), non-finite outputs, a constant answer."""
    scored = [d[f.scored] for d, f in zip(disps, frames, strict=True)]
    values = np.concatenate(scored)
    truth = np.concatenate([f.disp[f.scored] for f in frames])
    finite = np.isfinite(values)
    if not finite.all():
        return (f"{(~finite).sum()} of {values.size} scored pixels are NaN or infinite (counted "
                "as wrong): the model's output")
    if bad3([-d for d in disps], frames)[0].high < ACCURACY_BAD3:
        return "the disparity looks negated (the sign of optical flow): return d >= 0"
    scale = float((values * truth).sum() / (truth * truth).sum())
    if abs(scale - 1) > SCALE_TOLERANCE and scale != 0:
        if bad3([d / scale for d in disps], frames)[0].high < ACCURACY_BAD3:
            return (f"the disparity looks scaled by {scale:.3g} (another unit, or pixels at "
                    "another resolution): return full-resolution pixels")
    if float(np.std(values)) < 0.5:
        return f"the output is nearly constant ({float(np.mean(values)):.1f} px)"
    return ""


def _accuracy(outputs: Outputs, frames: list[Frame]) -> statistics.Interval:
    return bad3(outputs.disps["paired"], frames)[0]


def _measured(interval: statistics.Interval, unit: str, bound: str,
              options: FrameOptions) -> dict:
    return {"figure": interval.estimate, "low": interval.low, "high": interval.high,
            "unit": unit, "bound": bound, "seed": options.seed, "frames": interval.frames}


@pytest.mark.matching
@pytest.mark.stereo_property("accuracy")
def test_random_dots_are_matched(request, matching_case, outputs, frames, frame_options):
    if outputs.untestable:
        not_tested(request, matching_case, "accuracy", outputs.untestable)
    interval, nonfinite = bad3(outputs.disps["paired"], frames)
    holds = interval.high < ACCURACY_BAD3
    cause = "" if holds else likely_cause(outputs.disps["paired"], frames)
    detail = (f"bad-3 {interval.text(1)} % on random dots (bound: the interval below "
              f"{ACCURACY_BAD3:g} %)" + (f"; likely cause: {cause}" if cause else ""))
    conclude(request, matching_case, "accuracy", holds, detail,
             **_measured(interval, "%", f"< {ACCURACY_BAD3:g}", frame_options))


def _collapse(request, case: StereoCase, outputs: Outputs, frames: list[Frame],
              options: FrameOptions, condition: str) -> None:
    if outputs.untestable:
        not_tested(request, case, condition, outputs.untestable)
    plain = _accuracy(outputs, frames)
    if not plain.high < ACCURACY_BAD3:
        not_tested(request, case, condition,
                   f"uninformative: the network does not match the plain frames (bad-3 "
                   f"{plain.text(1)} %), so failing on unmatchable ones says nothing")
    interval, _ = bad3(outputs.disps[condition], frames)
    conclude(request, case, condition, interval.low > COLLAPSE_BAD3,
             f"bad-3 {interval.text(1)} % with an {condition} right view, where nothing "
             f"matches (bound: the interval above {COLLAPSE_BAD3:g} %)",
             **_measured(interval, "%", f"> {COLLAPSE_BAD3:g}", options))


@pytest.mark.matching
@pytest.mark.stereo_property("anticorrelated")
def test_an_anticorrelated_right_view_makes_accuracy_collapse(request, matching_case, outputs,
                                                              frames, frame_options):
    _collapse(request, matching_case, outputs, frames, frame_options, "anticorrelated")


@pytest.mark.matching
@pytest.mark.stereo_property("uncorrelated")
def test_an_unrelated_right_view_makes_accuracy_collapse(request, matching_case, outputs,
                                                         frames, frame_options):
    _collapse(request, matching_case, outputs, frames, frame_options, "uncorrelated")


@pytest.mark.matching
@pytest.mark.stereo_property("binocular")
def test_the_output_depends_on_the_right_view(request, matching_case, outputs, frame_options):
    if outputs.untestable:
        not_tested(request, matching_case, "binocular", outputs.untestable)
    change = mean_change(outputs.disps["paired"], outputs.disps["uncorrelated"])
    conclude(request, matching_case, "binocular", change.low > BINOCULAR_CHANGE,
             f"replacing the right view by an unrelated one changes the disparity by "
             f"{change.text(2)} px on average (bound: the interval above "
             f"{BINOCULAR_CHANGE:g} px)",
             **_measured(change, "px", f"> {BINOCULAR_CHANGE:g}", frame_options))


@pytest.fixture(scope="session")
def cue_frames(frame_options: FrameOptions) -> list[CueFrame]:
    return make_cue_frames(frame_options)


@pytest.fixture(scope="session")
def cue_outputs(matching_case: StereoCase, cue_frames: list[CueFrame],
                frame_options: FrameOptions) -> Outputs:
    """The model's disparity on the cue-conflict frames (``disps["cue"]``), once per model."""
    why = matching_case.untestable_on(frame_options)
    if why:
        return Outputs({}, why)
    disps = matching_case.call(predict, [(f.left, f.right) for f in cue_frames],
                               what="predicting the matching suite's cue-conflict frames")
    return Outputs({"cue": disps})


@pytest.mark.matching
@pytest.mark.stereo_property("monocular_reliance")
def test_the_disparity_follows_the_views_not_the_picture(request, matching_case, cue_outputs,
                                                         cue_frames, frame_options):
    if cue_outputs.untestable:
        not_tested(request, matching_case, "monocular_reliance", cue_outputs.untestable)
    index = reliance_index(cue_outputs.disps["cue"], [f.disp for f in cue_frames],
                           [f.cue_disp for f in cue_frames],
                           [f.scored for f in cue_frames]).pooled
    conclude(request, matching_case, "monocular_reliance", index.high < RELIANCE_BOUND,
             f"monocular-reliance index {index.text(2)} on cue-conflict frames, whose left "
             f"view depicts another scene than the views match (bound: the interval below "
             f"{RELIANCE_BOUND:g})",
             **_measured(index, "", f"< {RELIANCE_BOUND:g}", frame_options))
