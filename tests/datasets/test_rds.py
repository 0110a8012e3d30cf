from __future__ import annotations

import dataclasses
import importlib.util
import pickle
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from dicc.datasets import (
    Compose,
    DatasetError,
    PhotometricAugment,
    RandomCrop,
    RDSDataset,
    get_dataset,
)


def test_reads_both_splits_with_the_schema_masks(rds_file):
    train, test = RDSDataset(rds_file), RDSDataset(rds_file, split="test")
    assert (len(train), len(test)) == (3, 2)
    assert train.max_disp == 12.0  # from the file's params
    sample = test[1]
    with h5py.File(rds_file) as handle:
        group = handle["test"]
        disp, hole, occ = group["disp_left"][1], group["hole_left"][1], group["occ_left"][1]
        np.testing.assert_allclose(sample["left"][0].numpy() * 255, group["left"][1], atol=1e-3)
        np.testing.assert_allclose(sample["right"][2].numpy() * 255, group["right"][1], atol=1e-3)
    assert sample["left"].shape == (3, 8, 16) and sample["left"].dtype == torch.float32
    np.testing.assert_array_equal(sample["valid"], (disp < 12) & ~hole)
    np.testing.assert_array_equal(sample["noc"], (disp < 12) & ~hole & ~occ)
    assert not sample["valid"][0, :3].any()  # disparity == max_disp is excluded
    assert sample["meta"]["path"].endswith("rds.h5::test/1") and sample["meta"]["index"] == 1
    assert "fg" not in sample


def test_max_disp_override_and_negative_index(rds_file):
    ds = RDSDataset(rds_file, max_disp=5.0)
    sample = ds[-1]
    assert sample["meta"]["index"] == 2 and sample["meta"]["max_disp"] == 5.0
    assert (sample["disp"][sample["valid"]] < 5).all()
    with pytest.raises(IndexError):
        ds[3]


def test_dataset_pickles_without_an_open_handle(rds_file):
    ds = RDSDataset(rds_file)
    first = ds[0]
    assert ds._file is not None
    clone = pickle.loads(pickle.dumps(ds))
    assert clone._file is None
    torch.testing.assert_close(clone[0]["left"], first["left"])


def test_workers_each_open_their_own_handle_and_are_reproducible(rds_file):
    transform = Compose([RandomCrop(4, 8, seed=1), PhotometricAugment(seed=2)])
    ds = RDSDataset(rds_file, transform=transform)
    ds[0]  # the parent holds an open handle; forked workers must not reuse it
    serial = list(DataLoader(ds, batch_size=1, num_workers=0))
    parallel = list(DataLoader(ds, batch_size=1, num_workers=2))
    assert ds._file is None  # closed before the workers were forked, reopened on demand
    for a, b in zip(serial, parallel, strict=True):
        for key in ("left", "right", "disp", "valid", "noc"):
            torch.testing.assert_close(a[key], b[key])
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["left"], serial[0]["left"][0])
    # Negative control: another seed gives another augmentation.
    other = RDSDataset(
        rds_file, transform=Compose([RandomCrop(4, 8, seed=9), PhotometricAugment(seed=8)])
    )
    assert not torch.equal(other[0]["left"], serial[0]["left"][0])


HOLD = (
    "import sys, h5py; f = h5py.File(sys.argv[1], sys.argv[2]); "
    "print('open', flush=True); sys.stdin.read()"
)


@pytest.mark.parametrize("mode", ["r", "r+"])
def test_readable_while_another_process_holds_the_file_open(rds_file, mode):
    # "r": another reader (shared lock); "r+": a writer's exclusive lock, read past it.
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(rds_file), mode],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "open"
        ds = RDSDataset(rds_file)
        assert ds[2]["left"].shape == (3, 8, 16)
        if mode == "r":  # other code in this process can still open it the usual way
            with h5py.File(rds_file) as handle:
                assert handle["train/left"].shape[0] == 3
    finally:
        holder.communicate("", timeout=30)


def test_missing_and_corrupt_files(tmp_path, rds_file):
    with pytest.raises(DatasetError, match=r"missing file .*nope\.h5.*rdsgen"):
        RDSDataset(tmp_path / "nope.h5")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(DatasetError, match="text.h5.*not a readable HDF5"):
        RDSDataset(tmp_path / "text.h5")
    data = rds_file.read_bytes()
    (tmp_path / "cut.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="cut.h5"):
        ds = RDSDataset(tmp_path / "cut.h5")
        [ds[i] for i in range(len(ds))]


def test_schema_problems_are_named(tmp_path, rds_file):
    with pytest.raises(DatasetError, match="no split 'val'.*train"):
        RDSDataset(rds_file, split="val")
    broken = tmp_path / "broken.h5"
    shutil.copy(rds_file, broken)
    with h5py.File(broken, "a") as handle:
        del handle["train/hole_left"]
        del handle.attrs["params"]
        handle.attrs["params"] = "[1, 2]"
    with pytest.raises(DatasetError, match="not a JSON object"):
        RDSDataset(broken)
    with h5py.File(broken, "a") as handle:
        handle.attrs["params"] = "{}"
    with pytest.raises(DatasetError, match="lacks dataset 'hole_left'"):
        RDSDataset(broken)
    with pytest.raises(DatasetError, match="no max_disp"):
        RDSDataset(broken, split="test")
    assert len(RDSDataset(broken, split="test", max_disp=4)) == 2


def test_corrupt_chunk_raises_dataset_error_on_read(tmp_path, rds_file):
    damaged = tmp_path / "damaged.h5"
    with h5py.File(rds_file) as handle:
        offset = handle["train/left"].id.get_chunk_info(1).byte_offset
        size = handle["train/left"].id.get_chunk_info(1).size
    data = bytearray(rds_file.read_bytes())
    data[offset : offset + size] = bytes(size)  # zero the compressed chunk of frame 1
    damaged.write_bytes(bytes(data))
    ds = RDSDataset(damaged)
    ds[0]
    with pytest.raises(DatasetError, match="frame 1 of .*damaged.h5"):
        ds[1]


def test_registry_defaults_to_rds_h5_in_the_working_directory(tmp_path, rds_file, monkeypatch):
    monkeypatch.chdir(rds_file.parent)
    assert len(get_dataset("rds")) == 3


def test_reads_frames_rendered_by_rdsgen(tmp_path, make_rds, warp_error):
    try:
        from rdsgen import RDSParams, generate_frame
    except ImportError as err:
        pytest.skip(f"rdsgen is not importable yet ({err})")
    params = RDSParams(height=32, width=64, max_disp=8.0, min_disp=2.0)
    frames = [generate_frame(params, seed) for seed in (1, 2)]
    path = make_rds(
        tmp_path / "rendered.h5",
        {"train": frames[:1], "test": frames[1:]},
        dataclasses.asdict(params),
    )
    sample = RDSDataset(path, split="test")[0]
    assert sample["meta"]["max_disp"] == 8.0
    np.testing.assert_array_equal(
        sample["valid"], ~frames[1]["hole_left"] & (frames[1]["disp_left"] < 8)
    )
    assert sample["noc"].sum() > 100
    assert warp_error(sample, +1) < 0.5 * warp_error(sample, -1)


def test_reads_a_file_written_by_the_rdsgen_command(tmp_path, warp_error):
    if importlib.util.find_spec("rdsgen.cli") is None:
        pytest.skip("the rdsgen command (rdsgen.cli) is not written yet")
    out = tmp_path / "real.h5"
    args = ["--n", "4", "--height", "32", "--width", "64", "--max-disp", "8", "--out", str(out)]
    subprocess.run(
        [sys.executable, "-m", "rdsgen.cli", *args], check=True, capture_output=True, timeout=120
    )
    ds = get_dataset("rds", root=out)
    assert ds.max_disp == 8 and len(ds) + len(RDSDataset(out, split="test")) == 4
    assert warp_error(ds[0], +1) < 0.5 * warp_error(ds[0], -1)
