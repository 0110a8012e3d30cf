from __future__ import annotations

import numpy as np
import pytest
import torch

from dicc.datasets import (
    Compose,
    DatasetError,
    Padding,
    PhotometricAugment,
    RandomCrop,
    VerticalJitter,
    make_sample,
    pad_to_multiple,
    unpad,
)
from dicc.datasets.transforms import shift_rows

H, W = 12, 20


def coded_sample(index: int = 0) -> dict:
    """Every field holds its own pixel coordinates, so that crops can be checked exactly."""
    code = (np.arange(H * W, dtype=np.float32).reshape(H, W) + 1) / (H * W + 1)
    image = np.repeat(code[..., None], 3, axis=2)
    meta = {
        "name": "t",
        "index": index,
        "path": "p",
        "max_disp": 2.0,
        "frame": "f",
        "split": "train",
    }
    return make_sample(image, image.copy(), code, meta, foreground=np.ones((H, W), bool))


def test_random_crop_cuts_every_field_at_the_same_window():
    out = RandomCrop(5, 8, seed=3)(coded_sample())
    code = out["left"][0]
    top, left = divmod(round(code[0, 0].item() * (H * W + 1)) - 1, W)
    expected = coded_sample()["disp"][top : top + 5, left : left + 8]
    assert out["left"].shape == (3, 5, 8) and out["fg"].shape == (5, 8)
    for key in ("disp", "valid", "noc"):
        assert out[key].shape == (5, 8)
    torch.testing.assert_close(out["disp"], expected)
    torch.testing.assert_close(out["right"][1], expected)


def test_crops_depend_on_seed_epoch_and_index_only():
    def windows(transform):
        return [transform(coded_sample(i))["disp"][0, 0].item() for i in range(8)]

    crop = RandomCrop(4, 4, seed=1)
    first = windows(crop)
    assert windows(RandomCrop(4, 4, seed=1)) == first
    assert len(set(first)) > 1  # indices get different windows
    assert windows(RandomCrop(4, 4, seed=2)) != first
    composed = Compose([crop])
    composed.set_epoch(1)
    assert windows(crop) != first


def test_crop_larger_than_the_image_or_off_the_model_multiple_is_refused():
    with pytest.raises(DatasetError, match="crop 13x8 is larger than the image 12x20"):
        RandomCrop(13, 8)(coded_sample())
    with pytest.raises(DatasetError, match="crop 240x570 is not a multiple of 48"):
        RandomCrop(240, 570, multiple=48)
    assert RandomCrop(240, 576, multiple=48).width == 576


def test_photometric_augmentation_is_per_view_and_bounded():
    sample = coded_sample()
    out = PhotometricAugment(noise=0.05, seed=4)(sample)
    assert not torch.equal(out["left"], out["right"])  # the views get their own draws
    assert 0 <= out["left"].min() and out["right"].max() <= 1
    torch.testing.assert_close(
        PhotometricAugment(noise=0.05, seed=4)(sample)["right"], out["right"]
    )
    assert torch.equal(out["disp"], sample["disp"])
    identity = PhotometricAugment(brightness=(1, 1), contrast=(1, 1), gamma=(1, 1), noise=0)
    torch.testing.assert_close(identity(sample)["left"], sample["left"])


def test_brightness_changes_the_mean():
    bright = PhotometricAugment(brightness=(1.5, 1.5), contrast=(1, 1), gamma=(1, 1), noise=0)
    out = bright(coded_sample())
    assert out["left"].mean() > 1.2 * coded_sample()["left"].mean()


def test_vertical_jitter_shifts_only_the_right_view():
    image = torch.arange(5.0)[None, :, None].expand(1, 5, 3)
    torch.testing.assert_close(shift_rows(image, 2.0)[0, :, 0], torch.tensor([2.0, 3, 4, 4, 4]))
    torch.testing.assert_close(
        shift_rows(image, -0.5)[0, :, 0], torch.tensor([0.0, 0.5, 1.5, 2.5, 3.5])
    )
    sample = coded_sample()
    out = VerticalJitter(max_shift=2.0, probability=1.0, seed=5)(sample)
    assert not torch.equal(out["right"], sample["right"])
    assert torch.equal(out["left"], sample["left"]) and torch.equal(out["disp"], sample["disp"])
    assert VerticalJitter(probability=0.0)(sample) is sample


def test_pad_to_multiple_and_unpad_round_trip():
    image = torch.rand(3, 5, 7)
    padded, padding = pad_to_multiple(image, 4)
    assert padded.shape == (3, 8, 8) and padding == Padding(0, 3, 0, 1)
    torch.testing.assert_close(padded[:, 7, :7], image[:, 4])  # edge repeated
    torch.testing.assert_close(unpad(padded, padding), image)
    batch, padding = pad_to_multiple(torch.rand(2, 3, 5, 7), 8)
    assert batch.shape == (2, 3, 8, 8)
    assert unpad(np.zeros((2, 8, 8)), padding).shape == (2, 5, 7)
    same, none = pad_to_multiple(image, 1)
    assert same is image and none == Padding(0, 0, 0, 0)


def test_padding_a_sample_keeps_padded_pixels_invalid():
    sample = coded_sample()
    padded, padding = pad_to_multiple(sample, 16)
    assert padded["left"].shape == (3, 16, 32) and padding == Padding(0, 4, 0, 12)
    assert not padded["valid"][H:].any() and not padded["fg"][:, W:].any()
    assert (padded["disp"][:, W:] == 0).all()
    assert torch.equal(unpad(padded["noc"], padding), sample["noc"])
    with pytest.raises(DatasetError, match="multiple"):
        pad_to_multiple(sample, 0)
