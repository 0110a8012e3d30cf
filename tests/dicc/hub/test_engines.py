"""dicc.hub.engines: the user-facing fast path and the engines, each pinned against the plain
fp32 path (``matching_impl=plain``, eager, no autocast).

Bounds (disparity, pixels, on a random-dot pair of 48x96 with the shipped dicc-rds):
fp32 engines within 1e-3 px of the plain path (float rounding: split first layer, folded BN);
bf16 within 0.1 px on average and 3 px at worst (8 mantissa bits; the soft-argmin averages
over D' candidates), int8 within 0.25 px on average and 3 px at worst (ONNX Runtime int8 on
dicc bench 96x192:24: 0.08 px mean, 0.39 px max). The engines that export the model to ONNX take
minutes to export on a loaded 2-core machine, so their DICC tests are slow; the fast tests
run the same runtime code on a hand-made ONNX graph.
"""

from __future__ import annotations

import copy
import importlib.util
import tempfile
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper, numpy_helper

import dicc
from dicc.devices import autocast
from dicc.errors import UsageError
from dicc.hub import engines
from dicc.hub.engines import (
    INSTALL,
    CompiledEngine,
    GraphEngine,
    TorchEngine,
    build_runtime,
    calibration_pairs,
    check_engine,
    compile_engine,
)
from dicc.hub.resolve import resolve_model
from dicc.precisions import ENGINE_NAMES

FP32_MAX = 1e-3
LOW_MEAN, LOW_MAX = {"bf16": 0.1, "int8": 0.25}, 3.0
HEIGHT, WIDTH = 48, 96


@pytest.fixture(scope="module")
def pair() -> tuple[torch.Tensor, torch.Tensor]:
    """A random-dot stereogram (rdsgen), (1, 3, 48, 96) left and right in [0, 1]."""
    left, right = calibration_pairs(HEIGHT, WIDTH, 48, count=1, seed=5)[0]
    return torch.from_numpy(left), torch.from_numpy(right)


@pytest.fixture(scope="module")
def plain(pair) -> dict[str, torch.Tensor]:
    """The plain fp32 path of dicc-rds on `pair`: the paper's matching net, eager."""
    model = dicc.load_pretrained("dicc-rds")
    model.matching_impl = "plain"
    with torch.no_grad():
        return model(*pair)


def _differences(out: dict[str, torch.Tensor], plain: dict[str, torch.Tensor]) -> tuple:
    """(max, mean) |disp difference| in pixels, after checking the output dict contract."""
    assert set(out) == set(plain)
    for key, value in out.items():
        assert value.shape == plain[key].shape and value.dtype == plain[key].dtype, key
    difference = (out["disp"] - plain["disp"]).abs()
    return float(difference.max()), float(difference.mean())


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_load_pretrained_with_a_precision_is_the_bench_path_as_a_plain_call(
        precision, pair, plain, request):
    if precision == "bf16":
        request.getfixturevalue("cpu_bf16")  # skips where this CPU has no bf16 convolutions
    model = dicc.load_pretrained("dicc-rds", precision=precision)
    assert model.precision == precision and f"precision={precision}" in repr(model)
    assert model.matching_mode == "chunked" and model.matching_impl == "fast"
    assert model.max_disp == 66 and model.checkpoint_info["model"] == "dicc"
    out = model(*pair)  # no no_grad, no autocast: the engine owns them
    # The bench's own call of the same model: bit for bit what the user gets.
    bench = dicc.load_pretrained("dicc-rds")
    bench.matching_mode = "chunked"
    with torch.no_grad(), autocast(torch.device("cpu"), precision):
        expected = bench(*pair)
    assert torch.equal(out["disp"], expected["disp"].float())
    worst, mean = _differences(out, plain)
    if precision == "fp32":
        assert worst < FP32_MAX
    else:
        assert mean < LOW_MEAN[precision] and worst < LOW_MAX


def test_without_a_precision_the_model_is_the_trainable_module_as_before():
    model = dicc.load_pretrained("dicc-rds")
    assert type(model).__name__ == "DICC" and not hasattr(model, "precision")
    assert model.matching_mode == "parallel"  # as saved


def test_load_checkpoint_and_resolve_take_a_precision_and_an_engine(pair):
    stem = dicc.hub.checkpoint.pretrained_path("dicc-rds")
    model = dicc.load_checkpoint(stem, precision="bf16")
    assert isinstance(model, TorchEngine) and model.precision == "bf16"
    loaded = resolve_model("dicc-rds", precision="bf16")
    assert (loaded.engine, loaded.precision) == ("torch", "bf16")
    assert loaded.has_entropy and loaded.model.num_candidates == 22
    assert resolve_model("dicc-rds").engine is None
    assert resolve_model("sgbm", engine="torch").model(*pair)["disp"].dtype == torch.float32


def test_unknown_engines_precisions_and_missing_packages_are_one_line(monkeypatch):
    with pytest.raises(UsageError, match="unknown engine 'tensorrt': choose from torch"):
        check_engine("tensorrt", "fp32")
    with pytest.raises(UsageError, match="engine onnxruntime runs fp32, int8, not 'bf16'"):
        check_engine("onnxruntime", "bf16")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "nncf" else real(name, *a))
    check_engine("openvino", "bf16")  # NNCF only quantizes
    with pytest.raises(UsageError, match=r"needs the Python package nncf.*" + INSTALL[:12]):
        check_engine("openvino", "int8")
    with pytest.raises(UsageError, match="sgbm has none: use --engine torch"):
        compile_engine(dicc.build_model("sgbm"), "onnxruntime")


def test_the_torch_free_engine_names_are_the_engines():
    assert tuple(engines.ENGINES) == ENGINE_NAMES  # dicc.precisions, for the command line


def test_a_broken_engine_install_names_the_fix_before_exporting(monkeypatch):
    def broken(name, *args):
        raise ImportError(f"No module named {name!r}", name=name)

    model = dicc.build_model("dicc-norefine", max_disp=12)
    monkeypatch.setattr(engines.importlib, "import_module", broken)
    monkeypatch.setattr(engines, "export_graph", lambda *a: pytest.fail("exported first"))
    with pytest.raises(UsageError, match=r"onnx cannot be imported .*dicc-stereo\[engines\]"):
        compile_engine(model, "onnxruntime")


def test_the_compile_engine_compiles_dicc_stage_by_stage_and_other_networks_whole():
    # The compiled call itself is a slow test (inductor compiles for tens of seconds).
    model = dicc.build_model("dicc-norefine", max_disp=12)
    engine = dicc.compile_engine(model, "compile", "bf16")  # the package's facade
    assert isinstance(engine, CompiledEngine) and engine.precision == "bf16"
    runner = engine.runner  # a copy: the user's model is not compiled
    assert runner is not model and model.matching_mode == "chunked"
    assert runner.matching_impl == "split" and "forward" not in vars(model.feature)
    assert runner.state_dict().keys() == model.state_dict().keys()
    assert all(torch.equal(value, model.state_dict()[key])
               for key, value in runner.state_dict().items())
    other = dicc.build_model("baseline3d", max_disp=12)
    whole = dicc.compile_engine(other, "compile").runner
    assert isinstance(whole, torch._dynamo.eval_frame.OptimizedModule)
    assert whole._orig_mod is other


@pytest.mark.slow
def test_the_compile_engine_compiles_each_stage_once_per_size_not_per_chunk():
    graphs = []

    def backend(graph, inputs):  # counts what dynamo hands the compiler; runs it eagerly
        graphs.append(graph)
        return graph.forward

    torch.manual_seed(0)
    model = dicc.build_model("dicc", max_disp=60).eval()  # 20 shifts: chunks of 8, 8 and 4
    pairs = {size: [torch.from_numpy(view) for view in calibration_pairs(*size, 60, 1)[0]]
             for size in ((48, 96), (72, 120))}
    eager = TorchEngine(copy.deepcopy(model))
    engine = CompiledEngine(model, "fp32", backend=backend)
    for size, pair in pairs.items():
        out = eager(*pair)
        before = len(graphs)
        got = engine(*pair)
        # Feature Net, Matching Net (every chunk), Refine Net: one graph each per size, or
        # none where the first size's graph takes the new one dynamic.
        assert len(graphs) - before <= 3, size
        engine(*pair)
        assert len(graphs) - before <= 3, size
        assert (got["disp"] - out["disp"]).abs().max() < FP32_MAX


def _tiny_graph(masked: bool = False) -> bytes:
    """A hand-made ONNX stereo graph: concat(left, right) -> conv 3x3 -> relu -> conv 3x3 ->
    ``disp`` (B, H, W); batch, H and W dynamic, as export_graph writes them. ``masked``: the
    first conv's weight is computed (weight * mask, as the split first layer's), unfolded."""
    rng = np.random.default_rng(0)
    weights = [numpy_helper.from_array(rng.standard_normal(shape).astype(np.float32) / 4, name)
               for name, shape in (("w1", (4, 6, 3, 3)), ("b1", (4,)), ("w2", (1, 4, 3, 3)))]
    weights.append(numpy_helper.from_array(np.array([1], np.int64), "axes"))
    weights.append(numpy_helper.from_array(np.ones((4, 6, 3, 3), np.float32), "mask"))
    nodes = [helper.make_node("Concat", ["left", "right"], ["x"], axis=1),
             helper.make_node("Mul", ["w1", "mask"], ["w1m"]),
             helper.make_node("Conv", ["x", "w1m" if masked else "w1", "b1"], ["h"],
                              pads=[1, 1, 1, 1]),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("Conv", ["r", "w2"], ["o"], pads=[1, 1, 1, 1]),
             helper.make_node("Squeeze", ["o", "axes"], ["disp"])]
    views = [helper.make_tensor_value_info(name, TensorProto.FLOAT, ["b", 3, "h", "w"])
             for name in ("left", "right")]
    disp = helper.make_tensor_value_info("disp", TensorProto.FLOAT, ["b", "h", "w"])
    graph = helper.make_graph(nodes, "tiny", views, [disp], weights)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    return model.SerializeToString()


@pytest.mark.parametrize("engine, precision", [
    ("onnxruntime", "fp32"), ("onnxruntime", "int8"), ("openvino", "fp32"), ("openvino", "bf16"),
])
def test_the_graph_runtimes_run_a_graph_in_each_precision(engine, precision):
    pytest.importorskip(engine)
    calibration = calibration_pairs(32, 64, 16, count=2)
    left, right = calibration[0]
    feed = {"left": left, "right": right}
    with tempfile.TemporaryDirectory() as folder:
        reference, built = Path(folder) / "reference", Path(folder) / "built"
        reference.mkdir(), built.mkdir()
        expected = build_runtime("onnxruntime", _tiny_graph(), "fp32", [], reference)(feed)[0]
        got = build_runtime(engine, _tiny_graph(), precision, calibration, built)(feed)[0]
    difference = np.abs(got - expected)
    scale = np.abs(expected).mean()
    if precision == "fp32":
        assert difference.max() < 1e-4 * max(scale, 1)
    else:  # bf16 or int8 (8 bits, ranges of two frames): not the same numbers, but near
        assert 0 < difference.mean() < 0.25 * scale


def test_weights_computed_in_the_graph_are_folded_for_the_int8_quantizers():
    graph = onnx.load_from_string(_tiny_graph(masked=True))
    folded = onnx.load_from_string(engines.fold_weights(graph))
    assert "Mul" in [n.op_type for n in graph.graph.node]
    assert "Mul" not in [n.op_type for n in folded.graph.node]


def test_openvino_int8_quantizes_a_folded_graph_with_nncf():
    # On DICC's own graph (the slow test below) NNCF fails on the unfolded split first layer;
    # this tiny graph only shows that the NNCF path runs on what fold_weights gives.
    pytest.importorskip("nncf")
    calibration = calibration_pairs(32, 64, 16, count=2)
    graph = engines.fold_weights(onnx.load_from_string(_tiny_graph(masked=True)))
    feed = {"left": calibration[0][0], "right": calibration[0][1]}
    with tempfile.TemporaryDirectory() as folder:
        reference, built = Path(folder) / "reference", Path(folder) / "built"
        reference.mkdir(), built.mkdir()
        expected = build_runtime("onnxruntime", graph, "fp32", [], reference)(feed)[0]
        got = build_runtime("openvino", graph, "int8", calibration, built)(feed)[0]
    difference = np.abs(got - expected)
    assert 0 < difference.mean() < 0.25 * np.abs(expected).mean()


def test_a_graph_engine_gives_the_output_dict_and_checks_the_size():
    model = dicc.build_model("dicc-norefine", max_disp=12)
    fake = GraphEngine(model, "onnxruntime", "int8", ("disp", "entropy"),
                       lambda feed: [feed["left"][:, 0].astype(np.float64), feed["right"][:, 0]])
    left, right = torch.rand(2, 1, 3, 48, 96).unbind(0)
    out = fake(left, right)
    assert set(out) == {"disp", "entropy"} and out["disp"].dtype == torch.float32
    assert torch.equal(out["disp"], left[:, 0]) and fake.cpu_only and fake.num_candidates == 4
    with pytest.raises(ValueError, match="at least 48 px"):
        fake(left[..., :40, :], right[..., :40, :])


@pytest.mark.slow
@pytest.mark.parametrize("engine, precision", [
    ("compile", "fp32"), ("compile", "bf16"), ("onnxruntime", "fp32"), ("onnxruntime", "int8"),
    ("openvino", "fp32"), ("openvino", "bf16"), ("openvino", "int8"),
])
def test_every_engine_of_dicc_rds_stays_near_the_plain_path(engine, precision, pair, plain):
    if engine != "compile":
        pytest.importorskip(engine)
    model = compile_engine(dicc.load_pretrained("dicc-rds"), engine, precision, (HEIGHT, WIDTH),
                           cache=False)  # the build itself, not the engine cache
    worst, mean = _differences(model(*pair), plain)
    if precision == "fp32":
        assert worst < FP32_MAX
    else:
        assert mean < LOW_MEAN[precision] and worst < LOW_MAX
