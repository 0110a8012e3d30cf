"""The RDS loader checks dtypes, shapes and params against the README's HDF5 schema before it
reads pixel data, and refuses a file that does not fit with one line (issue 11, item 6)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from dicc.datasets import DatasetError, RDSDataset
from dicc.datasets.io import MAX_PIXELS, MAX_SIDE
from dicc.datasets.rds import DTYPES


def edited(rds_file: Path, tmp_path: Path, name: str, field: str, data) -> Path:
    """A copy of ``rds_file`` whose ``test/<field>`` holds ``data`` instead."""
    path = tmp_path / name
    shutil.copy(rds_file, path)
    with h5py.File(path, "a") as handle:
        del handle["test"][field]
        handle["test"][field] = data
    return path


def with_params(rds_file: Path, tmp_path: Path, params: str) -> Path:
    path = tmp_path / "params.h5"
    shutil.copy(rds_file, path)
    with h5py.File(path, "a") as handle:
        handle.attrs["params"] = params
    return path


def huge_frames(path: Path, height: int, width: int) -> Path:
    """A file whose splits declare one frame of height x width; nothing is written, so the
    file stays a few KiB (HDF5 allocates chunks only when they are written)."""
    with h5py.File(path, "w") as handle:
        handle.attrs["params"] = json.dumps({"max_disp": 12.0})
        handle.attrs["seed"] = 0
        handle.attrs["version"] = "test"
        for split in ("train", "test"):
            group = handle.create_group(split)
            for field, dtype in DTYPES.items():
                group.create_dataset(
                    field,
                    shape=(1, height, width),
                    dtype=dtype,
                    # HDF5 takes no chunk shape for an empty frame, nor one beyond the frame.
                    chunks=(1, min(height, 64), min(width, 64)) if height and width else None,
                )
            group["frame_seed"] = np.zeros(1, np.int64)
    return path


def test_float_images_in_0_1_are_refused_not_divided_again(tmp_path, rds_file):
    with h5py.File(rds_file) as handle:
        left = handle["test/left"][()].astype(np.float32) / 255.0
    path = edited(rds_file, tmp_path, "float.h5", "left", left)
    with pytest.raises(DatasetError, match=r"float\.h5.*test/left.*float32.*expected uint8"):
        RDSDataset(path, split="test")


@pytest.mark.parametrize(
    ("field", "data"),
    [
        ("right", np.array([[[b"ab"] * 16] * 8] * 2)),  # fixed-length strings
        ("disp_left", np.array([[["x"] * 16] * 8] * 2, dtype=h5py.string_dtype())),
        ("disp_left", np.ones((2, 8, 16), np.float64)),  # the schema says float32
        ("occ_left", np.ones((2, 8, 16), np.uint8)),  # 0/1 or 0/255? the schema says bool
    ],
)
def test_wrong_dtypes_are_named_with_the_expected_one(tmp_path, rds_file, field, data):
    path = edited(rds_file, tmp_path, "typed.h5", field, data)
    expected = {"right": "uint8", "disp_left": "float32", "occ_left": "bool"}[field]
    with pytest.raises(DatasetError, match=rf"typed\.h5.*test/{field}.*expected {expected}"):
        RDSDataset(path, split="test")
    RDSDataset(path, split="train")  # the other split is intact


def test_a_group_in_place_of_a_dataset_and_a_bad_frame_seed(tmp_path, rds_file):
    path = tmp_path / "group.h5"
    shutil.copy(rds_file, path)
    with h5py.File(path, "a") as handle:
        del handle["test/hole_left"]
        handle["test"].create_group("hole_left")
        del handle["train/frame_seed"]
        handle["train/frame_seed"] = np.zeros(7, np.int64)
    with pytest.raises(DatasetError, match=r"group\.h5.*test/hole_left is not a dataset"):
        RDSDataset(path, split="test")
    with pytest.raises(DatasetError, match=r"group\.h5.*train/frame_seed.*\(7,\).*\(3,\)"):
        RDSDataset(path, split="train")


@pytest.mark.parametrize(
    "value", ['"abc"', "[1]", "true", "NaN", "-Infinity", "0", "null", "1" + "0" * 400, "16385"]
)
def test_params_max_disp_that_is_not_a_positive_number(tmp_path, rds_file, value):
    path = with_params(rds_file, tmp_path, f'{{"max_disp": {value}}}')
    with pytest.raises(DatasetError, match=r"params\.h5.*params.*max_disp.*positive number"):
        RDSDataset(path, split="test")


@pytest.mark.parametrize(
    ("height", "width"), [(100_000, 100_000), (MAX_SIDE + 1, 1), (8, 0), (MAX_SIDE, MAX_SIDE)]
)
def test_implausibly_large_or_empty_frames_are_refused_before_reading(tmp_path, height, width):
    assert MAX_SIDE * MAX_SIDE > MAX_PIXELS  # the last case is refused by its pixel count
    path = huge_frames(tmp_path / "huge.h5", height, width)
    with pytest.raises(DatasetError, match=rf"huge\.h5.*test.*{height}x{width}.*{MAX_SIDE} px"):
        RDSDataset(path, split="test")


def test_the_largest_plausible_frame_shape_opens(tmp_path):
    path = huge_frames(tmp_path / "big.h5", MAX_PIXELS // MAX_SIDE, MAX_SIDE)
    assert len(RDSDataset(path, split="test")) == 1  # nothing read yet


def eval_cli(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "dicc",
            "eval",
            "--model",
            "ssd",
            "--data",
            str(path),
            "--limit",
            "1",
            "--device",
            "cpu",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_dicc_eval_refuses_float_images_with_one_line(tmp_path, rds_file):
    with h5py.File(rds_file) as handle:
        left = handle["test/left"][()].astype(np.float32) / 255.0
    result = eval_cli(edited(rds_file, tmp_path, "float.h5", "left", left))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "float.h5" in result.stderr and "uint8" in result.stderr


def test_dicc_eval_refuses_huge_frames_with_one_line(tmp_path):
    result = eval_cli(huge_frames(tmp_path / "huge.h5", 100_000, 100_000))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "huge.h5" in result.stderr and "100000x100000" in result.stderr
