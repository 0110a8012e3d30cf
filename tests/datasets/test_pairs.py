from __future__ import annotations

import numpy as np
import pytest

from dicc.datasets import DatasetError, PairsDataset, get_dataset
from dicc.datasets.io import write_image
from dicc.datasets.pairs import partner


@pytest.mark.parametrize(
    ("left", "right"),
    [
        ("left/0001.png", "right/0001.png"),
        ("scene_left.jpg", "scene_right.jpg"),
        ("Adirondack/im0.png", "Adirondack/im1.png"),
        ("a_L.png", "a_R.png"),
        ("image_2/000000_10.png", "image_3/000000_10.png"),
        ("left/left_003.png", "left/right_003.png"),  # the file name wins over the folder
    ],
)
def test_naming_conventions(left, right):
    assert right in partner(left)


def test_no_partner_for_words_that_merely_contain_a_token():
    assert partner("leftover/Lamp.png") == []


def test_folder_of_pairs_without_ground_truth(tmp_path, rng):
    for name in (
        "left/0001.png",
        "right/0001.png",
        "left/0002.png",
        "right/0002.png",
        "x_left.png",
        "x_right.png",
    ):
        write_image(tmp_path / name, rng.integers(0, 256, (4, 6, 3), dtype=np.uint8))
    write_image(tmp_path / "lonely_left.png", np.zeros((4, 6), np.uint8))
    ds = get_dataset("pairs", tmp_path)
    assert [frame for *_, frame in ds.pairs] == ["left/0001", "left/0002", "x_left"]
    sample = ds[0]
    assert (
        sample["left"].shape == (3, 4, 6) and not sample["valid"].any() and not sample["noc"].any()
    )
    assert (sample["disp"] == 0).all() and sample["meta"]["path"].endswith("left/0001.png")


def test_two_explicit_paths(tmp_path, rng):
    for name in ("a.png", "b.png"):
        write_image(tmp_path / name, rng.integers(0, 256, (3, 5), dtype=np.uint8))
    explicit = PairsDataset((tmp_path / "a.png", tmp_path / "b.png"))
    joined = PairsDataset(f"{tmp_path / 'a.png'},{tmp_path / 'b.png'}")
    assert len(explicit) == len(joined) == 1
    assert explicit[0]["right"].shape == (3, 3, 5)
    assert (explicit[0]["left"] == joined[0]["left"]).all()


def test_bad_pairs_are_named(tmp_path, rng):
    with pytest.raises(DatasetError, match="no stereo pairs found"):
        PairsDataset(tmp_path)
    with pytest.raises(DatasetError, match="missing image .*a.png"):
        PairsDataset([tmp_path / "a.png", tmp_path / "b.png"])
    write_image(tmp_path / "a.png", np.zeros((3, 5), np.uint8))
    write_image(tmp_path / "b.png", np.zeros((3, 6), np.uint8))
    with pytest.raises(DatasetError, match="a.png: left image is 3x5 but the right one is 3x6"):
        PairsDataset([tmp_path / "a.png", tmp_path / "b.png"])[0]
    with pytest.raises(DatasetError, match="expected two paths"):
        PairsDataset([tmp_path / "a.png"])
