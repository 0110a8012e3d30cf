"""Bad input: one ValueError naming the problem, for every model."""

import numpy as np
import pytest
import torch

import dicc


def _pair(shape=(1, 3, 64, 96)):
    return torch.rand(shape), torch.rand(shape)


BAD_INPUTS = {
    "different sizes": (
        (torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 99)),
        "differ in shape.*crop or resize",
    ),
    "four channels": (_pair((1, 4, 64, 96)), "1 or 3 channels, got 4"),
    "no batch dimension": (_pair((3, 64, 96)), r"must be \(B, C, H, W\)"),
    "uint8": (
        ((torch.rand(1, 3, 64, 96) * 255).byte(), (torch.rand(1, 3, 64, 96) * 255).byte()),
        "floating point.*float\\(\\) / 255",
    ),
    "0..255 floats": ((torch.rand(1, 3, 64, 96) * 255, torch.rand(1, 3, 64, 96)), "divide"),
    "negative": ((torch.rand(1, 3, 64, 96) - 0.5, torch.rand(1, 3, 64, 96)), r"\[0, 1\]"),
    "nan": ((torch.full((1, 3, 64, 96), float("nan")), torch.rand(1, 3, 64, 96)), "NaN"),
    "numpy": ((np.zeros((1, 3, 64, 96), np.float32),) * 2, "torch.Tensor"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
@pytest.mark.parametrize("name", ["dicc", "ssd", "regression"])
def test_bad_input_is_a_value_error(name, case):
    (left, right), message = BAD_INPUTS[case]
    model = dicc.build_model(name, max_disp=12).eval()
    with pytest.raises(ValueError, match=message):
        model(left, right)


@pytest.mark.parametrize(
    ("name", "minimum"), [("dicc", 48), ("baseline3d", 48), ("ssd", 3), ("regression", 64)]
)
def test_images_below_the_minimum_are_refused(name, minimum):
    model = dicc.build_model(name, max_disp=12).eval()
    with pytest.raises(ValueError, match=f"at least {minimum}x{minimum} pixels, got"):
        model(*_pair((1, 3, minimum - 1, 96)))
    assert model.min_size == minimum


def test_slight_resampling_overshoot_is_accepted():
    left, right = _pair()
    left[0, 0, 0, 0] = 1.0005
    with torch.no_grad():
        dicc.build_model("ssd", max_disp=12).eval()(left, right)


def test_bad_shifts_and_feature_pairs():
    model = dicc.build_model("dicc", max_disp=12).eval()
    feat = torch.zeros(1, 32, 4, 8)
    with pytest.raises(ValueError, match="shifts is empty"):
        model.matching_cost(feat, feat, [])
    with pytest.raises(ValueError, match="integers on the feature grid, got 1.5"):
        model.matching_cost(feat, feat, [0, 1.5])
    with pytest.raises(ValueError, match="one shape"):
        model.matching_cost(feat, feat[..., :7], [0])
