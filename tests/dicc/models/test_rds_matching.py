"""Matching behaviour on random-dot stereograms (``pytest -m matching``): no context to map,
so only a model that really matches pixels gets these right. Untrained models only: the
hand-crafted SSD cost and the entropy of its volume (tests that need trained weights join with
the training issue)."""

import numpy as np
import pytest
import torch

import dicc
from rdsgen import RDSParams, frame_seed, generate_frame

pytestmark = pytest.mark.matching

PARAMS = RDSParams(n=3, height=96, width=192, max_disp=30.0, min_disp=4.0, seed=11, max_objects=3)
MAX_DISP = 48  # model range, beyond the frames' 30 px


def _tensor(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(image).float()[None, None] / 255


@pytest.fixture(scope="module")
def frames():
    return [generate_frame(PARAMS, frame_seed(PARAMS.seed, i)) for i in range(PARAMS.n)]


@pytest.fixture(scope="module")
def ssd():
    return dicc.build_model("ssd", max_disp=MAX_DISP).eval()


def _run(model, left, right):
    with torch.no_grad():
        return model(_tensor(left), _tensor(right))


def test_ssd_winner_take_all_is_right_on_most_visible_pixels(frames, ssd):
    for frame in frames:
        cost = _run(ssd, frame["left"], frame["right"])["cost"][0]
        # Compare on the 1/3 grid: cell (i, j) is centred on pixel (3i + 1, 3j + 1).
        wta = 3.0 * cost.argmin(0).numpy()
        centre = (slice(1, None, 3), slice(1, None, 3))
        gt = frame["disp_left"][centre]
        visible = ~(frame["occ_left"] | frame["hole_left"])[centre]
        # Candidates are 3 px apart: the nearest is at most 1.5 px off.
        right = np.abs(wta - gt)[visible] <= 2.0
        assert right.mean() > 0.9, f"WTA right on {right.mean():.1%} of visible pixels"


def test_entropy_is_higher_on_holes_and_occlusions(frames, ssd):
    matched, unmatched = [], []
    for frame in frames:
        entropy = _run(ssd, frame["left"], frame["right"])["entropy"][0].numpy()
        nowhere = frame["occ_left"] | frame["hole_left"]
        assert nowhere.any() and (~nowhere).any()
        matched.append(entropy[~nowhere].mean())
        unmatched.append(entropy[nowhere].mean())
    assert min(unmatched) > 2 * max(matched), (matched, unmatched)


def test_an_unrelated_right_image_raises_the_entropy(frames, ssd):
    for frame, other in zip(frames, frames[1:] + frames[:1], strict=True):
        paired = _run(ssd, frame["left"], frame["right"])["entropy"].mean().item()
        unrelated = _run(ssd, frame["left"], other["right"])["entropy"].mean().item()
        assert unrelated > 2 * paired, (paired, unrelated)


def test_a_random_network_does_not_pass_for_a_matcher(frames):
    # Control: the same WTA test fails for the untrained DICC (features and matching net are
    # random), so passing it above means the SSD cost really matches.
    torch.manual_seed(0)
    model = dicc.build_model("dicc-norefine", max_disp=MAX_DISP).eval()
    frame = frames[0]
    cost = _run(model, frame["left"], frame["right"])["cost"][0]
    centre = (slice(1, None, 3), slice(1, None, 3))
    visible = ~(frame["occ_left"] | frame["hole_left"])[centre]
    right = np.abs(3.0 * cost.argmin(0).numpy() - frame["disp_left"][centre])[visible] <= 2.0
    assert right.mean() < 0.5
