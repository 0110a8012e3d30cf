from __future__ import annotations

import numpy as np
import pytest

from dicc.datasets import DatasetError, Middlebury2014Dataset, get_dataset


def test_native_half_resolution_folder(tmp_path, make_scene, scene_gt):
    disp, mask = scene_gt()
    make_scene(tmp_path / "MiddEval3/trainingH/Adirondack", disp, mask, ndisp=145)
    ds = get_dataset("middlebury2014", tmp_path)  # the parent of MiddEval3 works too
    assert ds.scale == 1.0 and ds.max_disp == 432 and ds.ndisp == [145]
    sample = ds[0]
    assert sample["meta"]["frame"] == "Adirondack"
    np.testing.assert_allclose(sample["disp"].numpy(), np.where(np.isfinite(disp), disp, 0))
    np.testing.assert_array_equal(sample["valid"], np.isfinite(disp))
    np.testing.assert_array_equal(sample["noc"], mask == 255)


def test_full_resolution_is_downsampled_with_disparity_scaled(tmp_path, make_scene, scene_gt):
    disp, mask = scene_gt(height=16, width=24)
    make_scene(tmp_path / "trainingF/Piano", disp, mask, ndisp=291)
    full = Middlebury2014Dataset(tmp_path, resolution="full")[0]
    ds = Middlebury2014Dataset(tmp_path, resolution="quarter")
    assert ds.scale == 0.25 and ds.max_disp == 216 and ds.ndisp == [73]
    quarter = ds[0]
    assert quarter["left"].shape == (3, 4, 6) and quarter["disp"].shape == (4, 6)
    # Disparity stays in pixels of the returned image: 10 / 20 px at full -> 2.5 / 5 px.
    assert set(quarter["disp"][quarter["valid"]].tolist()) == {2.5, 5.0}
    assert np.allclose(quarter["left"].mean(), full["left"].mean(), atol=0.01)  # area average
    assert not quarter["valid"][0, 0] and not quarter["noc"][0, 0]


def test_lower_resolutions_are_never_upsampled(tmp_path, make_scene, scene_gt):
    disp, mask = scene_gt()
    make_scene(tmp_path / "MiddEval3/trainingQ/Motorcycle", disp, mask, ndisp=70)
    with pytest.raises(DatasetError, match="found only quarter, which cannot be upsampled"):
        Middlebury2014Dataset(tmp_path, resolution="half")
    with pytest.raises(DatasetError, match="resolution 'eighth'"):
        Middlebury2014Dataset(tmp_path, resolution="eighth")


def test_test_split_and_plain_scene_folders(tmp_path, make_scene, scene_gt):
    disp, mask = scene_gt()
    make_scene(tmp_path / "MiddEval3/testH/Australia", disp, None, ndisp=100, gt=False)
    sample = Middlebury2014Dataset(tmp_path, split="test")[0]
    assert not sample["valid"].any()
    plain = tmp_path / "perfect"
    make_scene(plain / "Bicycle1-perfect", disp, None, ndisp=180)
    (plain / "Bicycle1-perfect/disp0GT.pfm").rename(plain / "Bicycle1-perfect/disp0.pfm")
    sample = Middlebury2014Dataset(plain, resolution="full")[0]
    np.testing.assert_array_equal(sample["noc"], np.isfinite(disp))  # no mask: noc = valid
    with pytest.raises(DatasetError, match="no train scenes"):
        Middlebury2014Dataset(tmp_path / "MiddEval3")
