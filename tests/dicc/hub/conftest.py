"""A stand-in for the ONNX export (which takes a minute) and a private engine cache, for the
tests of the engine cache and of engine auto."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from onnx import ModelProto, TensorProto, helper, numpy_helper

from dicc.hub import engines


def stand_in_graph(keys: tuple[str, ...]) -> ModelProto:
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
def exports(monkeypatch) -> list[tuple[str, ...]]:
    """export_graph replaced by :func:`stand_in_graph`; the list of the output keys of each
    export made."""
    made: list[tuple[str, ...]] = []

    def export(model, keys, example, dynamic=True, opset=engines.DEFAULT_OPSET):
        made.append(tuple(keys))
        return SimpleNamespace(model_proto=stand_in_graph(tuple(keys)))

    monkeypatch.setattr(engines, "export_graph", export)
    return made


@pytest.fixture
def cache_dir(tmp_path, monkeypatch) -> Path:
    """A private engine cache ($DICC_CACHE_DIR), not yet created."""
    folder = tmp_path / "engine-cache"
    monkeypatch.setenv("DICC_CACHE_DIR", str(folder))
    return folder
