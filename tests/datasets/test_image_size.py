"""Images whose header claims an implausible size are refused with one line before they are
decoded (issue 11, item 13); tiny images still read."""

from __future__ import annotations

import io
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dicc.datasets import DatasetError, PairsDataset, read_image
from dicc.datasets.io import MAX_SIDE, read_mask


def png_claiming(path: Path, height: int, width: int) -> Path:
    """A 4x4 PNG whose IHDR is rewritten to claim height x width (a few dozen bytes)."""
    buffer = io.BytesIO()
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(buffer, format="PNG")
    data = bytearray(buffer.getvalue())
    # Signature (8 bytes), then IHDR: length (4), type (4), width, height, ..., CRC (4).
    struct.pack_into(">II", data, 16, width, height)
    struct.pack_into(">I", data, 29, zlib.crc32(bytes(data[12:29])))
    path.write_bytes(bytes(data))
    return path


def test_a_decompression_bomb_names_the_file_the_limit_and_the_fix(tmp_path):
    path = png_claiming(tmp_path / "bomb.png", 100_000, 100_000)
    with pytest.raises(DatasetError, match=rf"bomb\.png.*{MAX_SIDE} px a side.*downscale"):
        read_image(path)
    with pytest.raises(DatasetError, match=rf"bomb\.png.*{MAX_SIDE} px a side"):
        read_mask(path)


def test_an_image_over_the_side_limit_is_refused_from_its_header(tmp_path):
    # Below Pillow's own limit (it would decode this), beyond the one every reader applies.
    path = tmp_path / "long.png"
    Image.fromarray(np.zeros((1, MAX_SIDE + 1), np.uint8)).save(path)
    with pytest.raises(DatasetError, match=rf"long\.png.*1x{MAX_SIDE + 1} px.*downscale"):
        read_image(path)
    Image.fromarray(np.zeros((1, MAX_SIDE), np.uint8)).save(path)
    assert read_image(path).shape == (1, MAX_SIDE, 3)


def test_a_one_pixel_pair_reads(tmp_path):
    # The datasets side takes any size from 1x1 up; whether a model can use it is the model's
    # (and dicc predict's) call.
    for view in ("left", "right"):
        Image.fromarray(np.full((1, 1, 3), 255, np.uint8)).save(tmp_path / f"x_{view}.png")
    sample = PairsDataset([tmp_path / "x_left.png", tmp_path / "x_right.png"])[0]
    assert sample["left"].shape == (3, 1, 1) and float(sample["right"].max()) == 1.0


def test_dicc_predict_refuses_a_decompression_bomb_with_one_line(tmp_path):
    left = png_claiming(tmp_path / "bomb_left.png", 100_000, 100_000)
    right = png_claiming(tmp_path / "bomb_right.png", 100_000, 100_000)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "dicc",
            "predict",
            str(left),
            str(right),
            "--model",
            "ssd",
            "--device",
            "cpu",
            "--out",
            str(tmp_path / "disp.png"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "bomb_left.png" in result.stderr and "downscale" in result.stderr
    assert not (tmp_path / "disp.png").exists()
