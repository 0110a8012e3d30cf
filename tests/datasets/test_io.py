from __future__ import annotations

import io
import struct

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from dicc.datasets import (
    DatasetError,
    read_kitti_png,
    read_pfm,
    save_disparity,
    write_kitti_png,
    write_pfm,
)
from dicc.datasets.io import decode_pfm, encode_kitti_png, encode_pfm, read_image, write_image
from dicc.errors import UsageError

FUZZ = settings(max_examples=150, deadline=None)


def test_dataset_error_is_a_usage_error():
    assert issubclass(DatasetError, UsageError)


@settings(max_examples=40, deadline=None)
@given(
    array=hnp.arrays(
        np.float32,
        st.tuples(st.integers(1, 5), st.integers(1, 5)).flatmap(
            lambda hw: st.sampled_from([hw, (*hw, 3)])
        ),
        elements=st.floats(width=32, allow_nan=True, allow_infinity=True),
    ),
    little=st.booleans(),
)
def test_pfm_round_trip_both_endiannesses(array, little):
    decoded = decode_pfm(encode_pfm(array, little_endian=little))
    assert decoded.dtype == np.float32 and decoded.shape == array.shape
    np.testing.assert_array_equal(decoded, array)  # NaN == NaN, inf kept


def test_pfm_rows_are_stored_bottom_to_top_and_endianness_follows_scale():
    # Hand-made files: the first stored row is the bottom one.
    bottom, top = [1.0, 2.0], [3.0, np.inf]
    little = b"Pf\n2 2\n-1.0\n" + struct.pack("<4f", *bottom, *top)
    big = b"Pf\n2\n2\n1.0\n" + struct.pack(">4f", *bottom, *top)  # size on two lines is legal
    for data in (little, big):
        np.testing.assert_array_equal(decode_pfm(data), [top, bottom])
    # Negative control: reading the big-endian raster as little-endian gives other numbers.
    wrong = b"Pf\n2 2\n-1.0\n" + struct.pack(">4f", *bottom, *top)
    assert not np.array_equal(decode_pfm(wrong), [top, bottom])


def test_pfm_colour_file_keeps_three_channels(tmp_path):
    array = np.arange(24, dtype=np.float32).reshape(2, 4, 3)
    write_pfm(tmp_path / "c.pfm", array, little_endian=False)
    assert (tmp_path / "c.pfm").read_bytes().startswith(b"PF\n4 2\n1.0\n")
    np.testing.assert_array_equal(read_pfm(tmp_path / "c.pfm"), array)


HEADERS = st.builds(
    lambda magic, width, height, scale, body: (
        magic + f"{width} {height}\n{scale}\n".encode() + body
    ),
    st.sampled_from([b"Pf\n", b"PF\n", b"pf\n"]),
    st.integers(-2, 4),
    st.integers(-2, 4),
    st.sampled_from(["-1.0", "1", "0", "nan", "inf", "x", "-2.5e0"]),
    st.binary(max_size=200),
)


@FUZZ
@given(st.binary(max_size=64) | st.binary(max_size=16).map(lambda b: b"Pf\n" + b) | HEADERS)
def test_pfm_reader_on_any_bytes_loads_or_raises_dataset_error(data):
    try:
        array = decode_pfm(data, "fuzz.pfm")
    except DatasetError as err:
        assert "fuzz.pfm" in str(err)
    else:
        assert array.dtype == np.float32 and array.ndim in (2, 3)


@FUZZ
@given(
    cut=st.integers(0, 200),
    flips=st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), max_size=3),
)
def test_pfm_reader_on_damaged_valid_files(cut, flips):
    data = bytearray(encode_pfm(np.linspace(0, 1, 30, dtype=np.float32).reshape(5, 6)))
    for position, value in flips:
        if position < len(data):
            data[position] = value
    try:
        decode_pfm(bytes(data[: len(data) - cut]), "damaged.pfm")
    except DatasetError as err:
        assert "damaged.pfm" in str(err)


def test_truncated_and_missing_pfm_files_name_the_file(tmp_path):
    path = tmp_path / "disp0GT.pfm"
    path.write_bytes(encode_pfm(np.ones((4, 4), np.float32))[:-5])
    with pytest.raises(DatasetError, match="disp0GT.pfm.*truncated"):
        read_pfm(path)
    with pytest.raises(DatasetError, match="missing.*nothing.pfm"):
        read_pfm(tmp_path / "nothing.pfm")
    path.write_bytes(b"P6\n4 4\n255\n" + bytes(48))
    with pytest.raises(DatasetError, match="not a PFM"):
        read_pfm(path)


def test_kitti_png_round_trip_and_submission_rules(tmp_path):
    disp = np.array([[0.0, 0.001, 1.0], [12.3456, 255.99, 300.0]], np.float32)
    valid = np.array([[False, True, True], [True, True, False]])
    write_kitti_png(tmp_path / "d.png", disp, valid)
    raw = np.asarray(Image.open(tmp_path / "d.png"))
    assert raw.dtype == np.uint16
    # round(d * 256), at least 1 where valid (0 would mean "no prediction"), 0 elsewhere.
    np.testing.assert_array_equal(raw, [[0, 1, 256], [3160, 65533, 0]])
    back = read_kitti_png(tmp_path / "d.png")
    assert np.isinf(back[~valid]).all()
    np.testing.assert_allclose(back[1, 0], 3160 / 256)
    # Default validity: finite and >= 0; clipped to the uint16 range.
    raw = np.asarray(Image.open(io.BytesIO(encode_kitti_png(np.array([[np.nan, -1, 1e6]])))))
    np.testing.assert_array_equal(raw, [[0, 0, 65535]])


def test_kitti_png_rejects_8_bit_and_corrupt_files(tmp_path):
    write_image(tmp_path / "rgb.png", np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(DatasetError, match="rgb.png.*16-bit"):
        read_kitti_png(tmp_path / "rgb.png")
    good = encode_kitti_png(np.ones((20, 20)))
    (tmp_path / "cut.png").write_bytes(good[: len(good) // 2])
    with pytest.raises(DatasetError, match="cut.png.*corrupt"):
        read_kitti_png(tmp_path / "cut.png")
    (tmp_path / "junk.png").write_bytes(b"not a png at all")
    with pytest.raises(DatasetError, match="junk.png"):
        read_image(tmp_path / "junk.png")


def test_read_image_replicates_gray_and_scales_16_bit(tmp_path):
    gray = np.array([[0, 128], [255, 7]], np.uint8)
    write_image(tmp_path / "g.png", gray)
    image = read_image(tmp_path / "g.png")
    assert image.shape == (2, 2, 3) and image.dtype == np.float32
    np.testing.assert_allclose(image[..., 1], gray / 255.0)
    Image.fromarray(np.array([[0, 65535]], np.uint16)).save(tmp_path / "g16.png")
    np.testing.assert_allclose(read_image(tmp_path / "g16.png")[0, :, 2], [0, 1])


@pytest.mark.parametrize("suffix", [".png", ".pfm", ".npy"])
def test_save_disparity_by_suffix(tmp_path, suffix):
    disp = torch.tensor([[1.5, 2.25], [100.0, 0.5]])
    path = tmp_path / "out" / f"pred{suffix}"
    save_disparity(path, disp)
    if suffix == ".png":
        back = read_kitti_png(path)
    elif suffix == ".pfm":
        back = read_pfm(path)
    else:
        back = np.load(path)
    np.testing.assert_allclose(back, disp.numpy(), atol=1 / 512)
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary file left


def test_save_disparity_rejects_unknown_suffix(tmp_path):
    with pytest.raises(DatasetError, match="unknown disparity format"):
        save_disparity(tmp_path / "pred.jpg", np.zeros((2, 2)))
