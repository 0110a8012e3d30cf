from __future__ import annotations

import numpy as np
import pytest
import torch

from dicc.datasets import DatasetError, ETH3DDataset, get_dataset
from dicc.datasets.io import write_image


def test_ground_truth_in_the_separate_gt_folder(tmp_path, make_scene, scene_gt):
    disp, mask = scene_gt()
    scene = tmp_path / "two_view_training/delivery_area_1l"
    make_scene(scene, disp, mask, ndisp=64)
    gt = tmp_path / "two_view_training_gt/delivery_area_1l"
    gt.mkdir(parents=True)
    for name in ("disp0GT.pfm", "mask0nocc.png"):
        (scene / name).rename(gt / name)
    gray = np.random.default_rng(1).integers(0, 256, disp.shape, dtype=np.uint8)
    write_image(scene / "im0.png", gray)  # ETH3D images are grayscale
    ds = get_dataset("eth3d", tmp_path)
    sample = ds[0]
    assert ds.max_disp == 48
    assert torch.equal(sample["left"][0], sample["left"][2])
    np.testing.assert_allclose(sample["left"][1].numpy(), gray / 255.0, atol=1e-6)
    # 20 px at the right half is < 48: valid; 255 in the mask marks non-occluded pixels.
    np.testing.assert_array_equal(sample["valid"], np.isfinite(disp))
    np.testing.assert_array_equal(sample["noc"], mask == 255)
    assert not get_dataset("eth3d", tmp_path, max_disp=15)[0]["valid"][:, -1].any()


def test_scene_folders_with_gt_inside_and_test_split(tmp_path, make_scene, scene_gt):
    disp, mask = scene_gt()
    make_scene(tmp_path / "scenes/playground_1l", disp, mask, ndisp=64)
    assert len(ETH3DDataset(tmp_path / "scenes")) == 1
    make_scene(tmp_path / "two_view_test/lakeside_1l", disp, None, ndisp=64, gt=False)
    assert not ETH3DDataset(tmp_path, split="test")[0]["valid"].any()
    with pytest.raises(DatasetError, match="no test frames.*two_view_test"):
        ETH3DDataset(tmp_path / "scenes", split="test")


def test_missing_ground_truth_is_named(tmp_path, make_scene, scene_gt):
    disp, mask = scene_gt()
    make_scene(tmp_path / "two_view_training/terrains_1s", disp, None, ndisp=64, gt=False)
    with pytest.raises(DatasetError, match="missing ground truth .*terrains_1s/disp0GT.pfm"):
        ETH3DDataset(tmp_path)[0]
