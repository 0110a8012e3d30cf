"""Fuzz the RDS loader with crafted HDF5 files (issue 11): a valid tiny file, then random
damage (missing or replaced groups, datasets and attributes, other dtypes and shapes, dangling
links, random params JSON). Opening and reading every frame either gives valid samples or
raises DatasetError, never another exception."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from dicc.datasets import DatasetError, RDSDataset
from dicc.datasets.io import MAX_SIDE
from dicc.datasets.rds import DTYPES

SPLITS = ("train", "test")
NAMES = (*DTYPES, "frame_seed")
OTHER_DTYPES = [
    np.uint8,
    np.int8,
    np.uint16,
    np.int32,
    np.int64,
    np.float16,
    np.float32,
    np.float64,
    np.bool_,
    np.complex64,
    "S3",
    ">f4",
    ">u2",
    h5py.string_dtype(),
]
JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**400), 10**400)
    | st.floats()
    | st.text(max_size=4),
    lambda children: (
        st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=4), children, max_size=3)
    ),
    max_leaves=6,
)
MAX_DISP = st.one_of(
    st.floats(-1, 1e9) | st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-5, 10**400),
    JSON,
)


def array(draw: st.DrawFn, dtype, shape: tuple[int, ...]) -> np.ndarray:
    """Random content of any dtype (NaN and inf included for floats)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    raw = rng.normal(0, 300, shape)
    raw[rng.random(shape) < 0.1] = draw(st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 255.0]))
    if np.dtype(dtype).kind in "fc":
        return raw.astype(dtype)
    finite = np.nan_to_num(raw, posinf=7, neginf=-7)
    if np.dtype(dtype).kind in "SO":
        return finite.astype(int).astype(str).astype(dtype)
    return finite.astype(dtype)


def valid_field(draw: st.DrawFn, name: str, shape: tuple[int, int, int]) -> np.ndarray:
    if name in ("left", "right"):
        return array(draw, np.uint8, shape) if draw(st.booleans()) else np.zeros(shape, np.uint8)
    if name == "frame_seed":
        return np.arange(shape[0], dtype=np.int64)
    return array(draw, DTYPES[name], shape)


def damage(draw: st.DrawFn, group: h5py.Group, name: str, shape: tuple[int, int, int]) -> None:
    """Replace dataset ``name`` of ``group`` by something that breaks the schema (or not)."""
    kind = draw(st.sampled_from(["drop", "dtype", "shape", "group", "dangling", "empty"]))
    del group[name]
    if kind == "dtype":
        group[name] = array(draw, draw(st.sampled_from(OTHER_DTYPES)), shape)
    elif kind == "shape":
        other = draw(st.lists(st.integers(0, 4), max_size=4).map(tuple))
        group[name] = array(draw, draw(st.sampled_from(OTHER_DTYPES)), other)
    elif kind == "group":
        group.create_group(name)
    elif kind == "dangling":
        group[name] = h5py.SoftLink("/nowhere")
    elif kind == "empty":
        group.create_dataset(name, data=h5py.Empty(DTYPES.get(name, np.int64)))


@st.composite
def crafted_file(draw: st.DrawFn, path: Path) -> Path:
    """Write a tiny rdsgen-like file at ``path``, damaged at random; returns ``path``."""
    shape = (draw(st.integers(0, 3)), draw(st.integers(1, 4)), draw(st.integers(1, 4)))
    with h5py.File(path, "w") as handle:
        params = {"max_disp": draw(MAX_DISP) if draw(st.booleans()) else 12.0}
        if draw(st.booleans()):
            params.update(draw(st.dictionaries(st.text(max_size=4), JSON, max_size=3)))
        params_text = json.dumps(params) if draw(st.integers(0, 9)) else json.dumps(draw(JSON))
        attrs = {"params": params_text, "seed": 3, "version": "fuzz"}
        for key in draw(st.sets(st.sampled_from(sorted(attrs)), max_size=1)):
            del attrs[key]
        handle.attrs.update(attrs)
        for split in SPLITS:
            group = handle.create_group(split)
            for name in NAMES:
                group[name] = valid_field(draw, name, shape)
        for _ in range(draw(st.integers(0, 2))):
            split = draw(st.sampled_from(SPLITS))
            target = draw(st.sampled_from([*NAMES, "<group>"]))
            if target == "<group>":
                del handle[split]
                if draw(st.booleans()):
                    handle[split] = np.zeros(3)
            elif isinstance(handle.get(split), h5py.Group) and target in handle[split]:
                damage(draw, handle[split], target, shape)
    return path


def check_sample(sample: dict, index: int, max_disp: float) -> None:
    """What every sample promises (dicc.datasets.sample)."""
    height, width = sample["disp"].shape
    for view in ("left", "right"):
        image = sample[view].numpy()
        assert image.shape == (3, height, width) and image.dtype == np.float32
        assert np.isfinite(image).all() and image.min() >= 0 and image.max() <= 1
    disp = sample["disp"].numpy()
    assert disp.dtype == np.float32 and np.isfinite(disp).all()
    valid, noc = sample["valid"].numpy(), sample["noc"].numpy()
    assert valid.dtype == noc.dtype == np.bool_ and not (noc & ~valid).any()
    assert ((disp[valid] > 0) & (disp[valid] < max_disp)).all()
    assert sample["meta"]["index"] == index


@settings(
    max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data(), split=st.sampled_from(SPLITS))
def test_crafted_files_give_valid_samples_or_a_dataset_error(tmp_path, data, split):
    path = data.draw(crafted_file(tmp_path / "fuzz.h5"))
    try:
        dataset = RDSDataset(path, split=split)
    except DatasetError as err:
        assert "\n" not in str(err) and "fuzz.h5" in str(err)
        event("refused on opening")  # --hypothesis-show-statistics tells how often
        return
    try:
        assert 0 < dataset.max_disp <= MAX_SIDE
        for index in range(len(dataset)):
            check_sample(dataset[index], index, dataset.max_disp)
        event("read every frame" if len(dataset) else "read an empty split")
    except DatasetError as err:
        assert "\n" not in str(err) and "fuzz.h5" in str(err)
        event("refused on reading")
    finally:
        dataset.close()  # the next example rewrites the file
