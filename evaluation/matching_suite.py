"""Black-box matching suite: does a stereo network match pixels, or guess from context?

Run on the project's models (``pytest -m matching`` in this repository) or on your own:

    pytest --pyargs dicc.evaluation.matching_suite -m matching --stereo-model pkg.mod:make

(any spec of :func:`dicc.hub.resolve.resolve_model`: shipped names, checkpoints,
``package.module:factory``, TorchScript and ONNX files). It needs only ``forward``:
``net(left, right)`` with (1, 3, H, W) images in [0, 1] returning the (1, H, W) disparity
(or a dict with ``disp``).

The frames are random-dot stereograms (``rdsgen``, :data:`PARAMS`: 4 frames of 64 x 128 px,
3-px binary dots, seed 2027, disparities in :data:`DISPARITY_RANGES`, 4..35 px): no shading,
no edges, no object a network could recognise, so the only way to the disparity is to match
the two views. Properties, each pooled over the frames, on the pixels that are neither holes
nor occluded:

- ``accuracy``: bad-3 (percent of pixels more than 3 px off) below :data:`ACCURACY_BAD3`;
- ``anticorrelated``: with the right view's contrast reversed (255 - right), nothing matches:
  bad-3 above :data:`COLLAPSE_BAD3`;
- ``uncorrelated``: with an unrelated random-dot right view (the right view of a frame of
  another seed), nothing matches: bad-3 above :data:`COLLAPSE_BAD3`;
- ``binocular``: replacing the right view by that unrelated one changes the disparity by more
  than :data:`BINOCULAR_CHANGE` px on average over the whole image; a network that mostly
  reads the left image barely changes.

Bounds, and the measurements they were set from (pooled over the 4 frames; SGBM and the
examples search 0..48 px, the shipped checkpoints their own 0..66 px):

==============  ======  ========  =======  =======  =========  ================  =========
property        bound   dicc-rds  SGBM     corrnet  left-only  regression-photo  best
                                                                                 constant
==============  ======  ========  =======  =======  =========  ================  =========
accuracy        < 20 %  3.2 %     2.8 %    3.6 %    86.5 %     89.1 %            52.3 %
anticorrelated  > 40 %  88.6 %    96.1 %   84.4 %   86.5 %     93.0 %            52.3 %
uncorrelated    > 40 %  93.8 %    88.4 %   81.9 %   86.5 %     89.9 %            52.3 %
binocular       > 2 px  21.5 px   15.0 px  10.1 px  0 px       3.9 px            0 px
==============  ======  ========  =======  =======  =========  ================  =========

(corrnet is ``examples/corrnet.py``, the block matcher written as a network; "best constant"
is the one disparity, 13 px, that scores best on all frames.) Each bound leaves a wide margin
to the models that must pass: over 5 times their worst accuracy (3.6 %); for the collapse,
3 times the share of pixels they still get right (corrnet: 18 % against the 60 % allowed);
5 times below their smallest change (10.1 px). The controls that must fail lie far on the
other side, and so does a constant guess on accuracy (2.6 times the bound). A network that
gives up on an unmatchable pair and answers a constant passes the collapse properties, as it
should.

Without ``--stereo-model`` the suite runs on ``dicc-rds`` and SGBM, which must pass, and on two
negative controls that must fail (the suite asserts the failure): :func:`make_left_only`, a
network that reads only the left image, and ``regression-photo``, trained on photo textures,
which guesses from context and collapses on random dots
(:data:`dicc.evaluation.pytest_plugin.MATCHING_MODELS`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dicc.evaluation import metrics
from dicc.evaluation.pytest_plugin import StereoCase
from rdsgen import RDSParams, frame_seed, generate_frame

# The frames' size, seed and dots; frame i spans the disparities DISPARITY_RANGES[i] (pixels).
# The ranges climb from frame to frame so that no constant guess is right on most frames:
# rdsgen keeps a frame's background in the far 40 % of its range, where a constant in the
# middle of a single range would already be within 3 px of most pixels.
PARAMS = RDSParams(n=4, height=64, width=128, seed=2027, max_objects=3)
DISPARITY_RANGES = ((4.0, 20.0), (9.0, 25.0), (14.0, 30.0), (19.0, 35.0))
UNRELATED_SEED = PARAMS.seed + 1  # the frames whose right views are the unrelated ones
ACCURACY_BAD3 = 20.0  # percent, upper bound
COLLAPSE_BAD3 = 40.0  # percent, lower bound
BINOCULAR_CHANGE = 2.0  # pixels, lower bound on the mean |disparity change|

CONDITIONS = ("paired", "anticorrelated", "uncorrelated")


@dataclass(frozen=True)
class Frame:
    """One RDS frame as the suite uses it: left, right, the anti-correlated and an unrelated
    right view (1, 3, H, W) in [0, 1]; ground truth (H, W) px; scored (H, W) bool."""

    views: dict[str, tuple[Tensor, Tensor]]
    disp: np.ndarray
    scored: np.ndarray


def _image(grey: np.ndarray) -> Tensor:
    """(H, W) uint8 -> (1, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(grey).float().div(255).expand(1, 3, *grey.shape).contiguous()


def suite_frames() -> list[Frame]:
    """The suite's frames (:data:`PARAMS`, :data:`DISPARITY_RANGES`), each with its three
    right views."""
    frames = []
    for i, (low, high) in enumerate(DISPARITY_RANGES):
        params = dataclasses.replace(PARAMS, min_disp=low, max_disp=high)
        frame = generate_frame(params, frame_seed(PARAMS.seed, i))
        other = generate_frame(params, frame_seed(UNRELATED_SEED, i))
        left = _image(frame["left"])
        rights = {"paired": frame["right"], "anticorrelated": 255 - frame["right"],
                  "uncorrelated": other["right"]}
        views = {name: (left, _image(right)) for name, right in rights.items()}
        scored = ~(frame["occ_left"] | frame["hole_left"])
        frames.append(Frame(views, frame["disp_left"], scored))
    return frames


class LeftOnlyNet(nn.Module):
    """Negative control: a 'network' that reads only the left image. It guesses disparity
    from a monocular cue (brighter = nearer, over a 9 x 9 neighbourhood) in 0..max_disp px;
    the right view never reaches the output."""

    def __init__(self, max_disp: int = 48) -> None:
        super().__init__()
        self.max_disp = max_disp

    def forward(self, left: Tensor, right: Tensor) -> Tensor:
        """(B, 3, H, W) pair in [0, 1] -> (B, H, W) disparity in pixels."""
        brightness = F.avg_pool2d(left.mean(dim=1, keepdim=True), 9, stride=1, padding=4,
                                  count_include_pad=False)
        return self.max_disp * brightness[:, 0]


def make_left_only(max_disp: int = 48) -> LeftOnlyNet:
    """Factory of the left-only control: ``--stereo-model
    dicc.evaluation.matching_suite:make_left_only``."""
    return LeftOnlyNet(max_disp)


@pytest.fixture(scope="session")
def frames() -> list[Frame]:
    return suite_frames()


@pytest.fixture(scope="session")
def outputs(matching_case: StereoCase, frames: list[Frame]) -> dict[str, list[np.ndarray]]:
    """Condition -> the model's (H, W) disparity on every frame, computed once per model
    (pytest groups the tests of one session-scoped parameter)."""
    model = matching_case.model
    if model.min_size > min(PARAMS.height, PARAMS.width):
        pytest.skip(f"{matching_case.id} needs images of at least {model.min_size} px a side; "
                    f"the matching suite's frames are {PARAMS.height}x{PARAMS.width}")
    with torch.no_grad():
        return {name: [metrics.to_numpy(model(*frame.views[name])["disp"]) for frame in frames]
                for name in CONDITIONS}


def _bad3(disps: list[np.ndarray], frames: list[Frame]) -> float:
    """Pooled bad-3 (percent) of ``disps`` over the scored pixels of ``frames``."""
    pooled = metrics.PooledMetrics()
    for disp, frame in zip(disps, frames, strict=True):
        pooled.update(disp, frame.disp, frame.scored)
    return pooled.result()["bad_3"]


def _check(case: StereoCase, prop: str, holds: bool, detail: str) -> None:
    """Assert that property ``prop`` holds, or for a negative control that it is violated."""
    if case.expects(prop):
        assert holds, f"{case.id}: {prop} property violated: {detail}"
    else:
        assert not holds, f"negative control {case.id}: {prop} was expected to be violated, " \
                          f"but {detail}"


@pytest.mark.matching
def test_random_dots_are_matched(matching_case, outputs, frames):
    bad = _bad3(outputs["paired"], frames)
    _check(matching_case, "accuracy", bad < ACCURACY_BAD3,
           f"bad-3 {bad:.1f} % on random dots (bound: below {ACCURACY_BAD3:g} %)")


@pytest.mark.matching
@pytest.mark.parametrize("condition", ["anticorrelated", "uncorrelated"])
def test_an_unmatchable_right_view_makes_accuracy_collapse(matching_case, outputs, frames,
                                                          condition):
    bad = _bad3(outputs[condition], frames)
    _check(matching_case, condition, bad > COLLAPSE_BAD3,
           f"bad-3 {bad:.1f} % with an {condition} right view, where nothing matches "
           f"(bound: above {COLLAPSE_BAD3:g} %)")


@pytest.mark.matching
def test_the_output_depends_on_the_right_view(matching_case, outputs):
    change = float(np.mean([np.abs(paired - unrelated).mean() for paired, unrelated in
                            zip(outputs["paired"], outputs["uncorrelated"], strict=True)]))
    _check(matching_case, "binocular", change > BINOCULAR_CHANGE,
           f"replacing the right view by an unrelated one changes the disparity by "
           f"{change:.2f} px on average (bound: above {BINOCULAR_CHANGE:g} px)")
