"""Tiny RDS files made with rdsgen itself, for training tests; users' modules; a stand-in
ONNX graph."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from onnx import ModelProto, TensorProto, helper, numpy_helper

from dicc.devices import cpu_bf16_supported
from rdsgen import RDSParams
from rdsgen.generate import encoded_frame
from rdsgen.io import DatasetWriter


def write_rds(path: Path, **options) -> Path:
    """An rdsgen HDF5 file of small frames (options override the tiny defaults)."""
    settings = dict(n=6, test_fraction=1 / 3, height=64, width=96, max_disp=12.0,
                    min_disp=2.0, seed=5, dot_size=3, max_objects=2)
    params = RDSParams(**{**settings, **options})
    with DatasetWriter(path, params) as writer:
        for index in range(params.n):
            writer.write(encoded_frame(params, index))
        writer.commit()
    return path


@pytest.fixture
def make_rds():
    """:func:`write_rds`, for tests that need other frames than :func:`rds_file`'s."""
    return write_rds


@pytest.fixture(scope="session")
def rds_file(tmp_path_factory) -> Path:
    """4 training and 2 test frames of 64x96, disparities 2-12 px."""
    return write_rds(tmp_path_factory.mktemp("rds") / "tiny.h5")


# ---------------------------------------------------------------- models: small inputs

SMALL_HEIGHT, SMALL_WIDTH = 48, 96  # the smallest DICC input: one 48-pixel cell high


@pytest.fixture
def small_pair():
    """A random (left, right) pair, (2, 3, 48, 96) float32 in [0, 1]."""
    import torch

    generator = torch.Generator().manual_seed(0)
    shape = (2, 3, SMALL_HEIGHT, SMALL_WIDTH)
    return torch.rand(shape, generator=generator), torch.rand(shape, generator=generator)


@pytest.fixture
def cpu_bf16() -> None:
    """Skips a test of bf16 on the CPU where this CPU has no bf16 convolutions (there
    ``--precision bf16`` is refused, as tests/dicc/train/test_train.py shows)."""
    if not cpu_bf16_supported():
        pytest.skip("this CPU has no bf16 convolutions (oneDNN needs AVX-512 BW/VL/DQ or "
                    "AVX-NE-CONVERT)")


@pytest.fixture
def install_module(tmp_path, monkeypatch) -> Iterator[Callable[[str, str], None]]:
    """``install(name, source)`` writes a user's module into `tmp_path`, which is importable and
    the working folder for the test; the modules are forgotten afterwards."""
    names: list[str] = []

    def install(name: str, source: str) -> None:
        (tmp_path / f"{name}.py").write_text(source)
        names.append(name)

    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    yield install
    for name in names:
        sys.modules.pop(name, None)


def _stand_in_graph(keys: tuple[str, ...]) -> ModelProto:
    """An ONNX graph with the inputs and output names export_graph gives: every output in
    `keys` is |conv3x3(concat(left, right))|, (B, H, W); batch, H and W dynamic."""
    weight = np.random.default_rng(0).standard_normal((1, 6, 3, 3)).astype(np.float32) / 4
    nodes = [helper.make_node("Concat", ["left", "right"], ["x"], axis=1),
             helper.make_node("Conv", ["x", "w"], ["c"], pads=[1, 1, 1, 1]),
             helper.make_node("Squeeze", ["c", "axes"], ["s"]),
             helper.make_node("Abs", ["s"], ["a"])]
    nodes += [helper.make_node("Identity", ["a"], [key]) for key in keys]
    views = [helper.make_tensor_value_info(name, TensorProto.FLOAT, ["b", 3, "h", "w"])
             for name in ("left", "right")]
    outputs = [helper.make_tensor_value_info(key, TensorProto.FLOAT, ["b", "h", "w"])
               for key in keys]
    constants = [numpy_helper.from_array(weight, "w"),
                 numpy_helper.from_array(np.array([1], np.int64), "axes")]
    graph = helper.make_graph(nodes, "stand-in", views, outputs, constants)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


@pytest.fixture
def stand_in_graph() -> Callable[[tuple[str, ...]], ModelProto]:
    """``stand_in_graph(keys)``: a small ONNX graph with the inputs and outputs an export
    gives (:func:`_stand_in_graph`), without the minute an export takes."""
    return _stand_in_graph
