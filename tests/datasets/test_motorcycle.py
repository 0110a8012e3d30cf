from __future__ import annotations

import pytest
import torch

from dicc.datasets import DatasetError, MotorcycleDataset, get_dataset


@pytest.fixture(scope="module")
def sample():
    return get_dataset("motorcycle")[0]


def test_loads_offline_in_the_sample_format(sample):
    assert sample["left"].shape == (3, 500, 741) and sample["disp"].shape == (500, 741)
    assert 0 <= sample["left"].min() and sample["left"].max() <= 1
    assert torch.isfinite(sample["disp"]).all()  # inf (unknown) became 0 and not valid
    assert 0.85 < sample["valid"].float().mean() < 0.99
    assert (sample["disp"][~sample["valid"]] == 0).all()
    assert sample["meta"]["name"] == "motorcycle" and sample["meta"]["max_disp"] == 216


def test_left_matches_right_shifted_by_minus_the_disparity(sample, warp_error):
    # Left (y, x) matches right (y, x - d): far better than the opposite sign or no shift.
    right_sign = warp_error(sample, +1, mask="valid")
    assert right_sign < 0.3 * warp_error(sample, -1, mask="valid")
    assert right_sign < 0.3 * warp_error(sample, 0, mask="valid")


def test_takes_no_root():
    with pytest.raises(DatasetError, match="takes no root"):
        MotorcycleDataset("/data")
