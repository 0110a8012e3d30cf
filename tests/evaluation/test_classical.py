import numpy as np
import pytest
import skimage.data
import torch

from dicc.evaluation import metrics
from dicc.evaluation.classical import SGBM, SGBMConfig, fill_from_row_neighbours


def _tensor(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255


def test_fill_takes_the_farther_neighbour():
    disp = np.array([[1.0, -1, -1, 5, -1], [-1, -1, -1, -1, -1]])
    filled = fill_from_row_neighbours(disp, disp < 0)
    np.testing.assert_array_equal(filled, [[1, 1, 1, 5, 5], [0, 0, 0, 0, 0]])


def test_sgbm_matches_the_motorcycle_pair():
    left, right, gt = skimage.data.stereo_motorcycle()
    out = SGBM(SGBMConfig(max_disp=64))(_tensor(left), _tensor(right))
    assert out["disp"].shape == (1, *gt.shape)
    m = metrics.compute(out["disp"][0], gt)
    # Far below what a wrong convention or a broken matcher would give (tens of pixels).
    assert m["epe"] < 3.0 and m["bad_3"] < 15.0


def test_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="unknown SGBM mode"):
        SGBM(SGBMConfig(mode="fast"))
