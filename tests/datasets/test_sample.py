from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from dicc.datasets import DatasetError, make_sample, valid_mask


def _meta(index: int = 0) -> dict:
    return {
        "name": "t",
        "index": index,
        "path": "p",
        "max_disp": 10.0,
        "frame": "f",
        "split": "train",
    }


def test_valid_mask_excludes_unknown_zero_and_at_or_beyond_max():
    disp = np.array([np.inf, np.nan, -1.0, 0.0, 0.5, 9.99, 10.0, 11.0], np.float32)
    np.testing.assert_array_equal(valid_mask(disp, 10.0), [0, 0, 0, 0, 1, 1, 0, 0])


def test_make_sample_cleans_unknowns_and_restricts_masks():
    image = np.zeros((2, 3, 3), np.float32)
    disp = np.array([[np.inf, 2.0, 3.0], [4.0, 20.0, np.nan]], np.float32)
    known = np.array([[1, 1, 0], [1, 1, 1]], bool)
    noc = np.array([[1, 0, 1], [1, 1, 1]], bool)
    fg = np.array([[1, 1, 1], [0, 0, 0]], bool)
    sample = make_sample(image, image, disp, _meta(), known=known, non_occluded=noc, foreground=fg)
    assert torch.isfinite(sample["disp"]).all()
    assert sample["disp"].dtype == torch.float32 and sample["left"].shape == (3, 2, 3)
    np.testing.assert_array_equal(sample["valid"], [[0, 1, 0], [1, 0, 0]])
    np.testing.assert_array_equal(sample["noc"], [[0, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(sample["fg"], [[0, 1, 0], [0, 0, 0]])


def test_make_sample_without_ground_truth_and_size_mismatch():
    image = np.zeros((2, 3, 3), np.float32)
    sample = make_sample(image, image, None, _meta())
    assert not sample["valid"].any() and not sample["noc"].any() and (sample["disp"] == 0).all()
    with pytest.raises(DatasetError, match="right one is 2x4"):
        make_sample(image, np.zeros((2, 4, 3), np.float32), None, _meta())
    with pytest.raises(DatasetError, match="ground truth is 3x3"):
        make_sample(image, image, np.zeros((3, 3), np.float32), _meta())


def test_samples_go_through_default_collate():
    image = np.random.default_rng(0).random((4, 5, 3), dtype=np.float32)
    samples = [
        make_sample(
            image,
            image,
            np.full((4, 5), 2.0, np.float32),
            _meta(i),
            foreground=np.ones((4, 5), bool),
        )
        for i in range(3)
    ]
    batch = next(iter(DataLoader(samples, batch_size=3)))
    assert batch["left"].shape == (3, 3, 4, 5) and batch["fg"].dtype == torch.bool
    assert batch["meta"]["index"].tolist() == [0, 1, 2] and batch["meta"]["name"] == ["t"] * 3
