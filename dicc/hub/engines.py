"""Inference engines: one stereo model run by PyTorch, torch.compile, ONNX Runtime or OpenVINO,
each behind the model's own call, ``engine(left, right) -> dict``.

:func:`compile_engine` is the one entry (``dicc predict/eval --engine``, ``dicc bench
'dicc?engine=...'``, ``dicc.load_pretrained(name, precision=...)``):

- ``torch`` (fp32, bf16, fp16 on CUDA): the model in eval mode under ``torch.inference_mode``
  and the precision's autocast, with chunked matching and the ``fast`` Matching Net.
- ``compile``: the same through ``torch.compile`` (inductor), DICC stage by stage with the
  chunk loop outside the graphs; each new input size compiles.
- ``onnxruntime`` (fp32, int8) and ``openvino`` (fp32, bf16, int8): the model exported to ONNX
  (:func:`export_graph`) and run on the CPU, int8 by post-training quantization calibrated on
  a few random-dot stereograms; built once per weights and versions and kept in the engine
  cache (:mod:`dicc.hub.engine_cache`). Needs ``pip install 'dicc-stereo[engines]'``.
- ``auto`` (the default of the plain calls, ``$DICC_ENGINE`` overrides it): the engine
  :func:`choose_engine` picks from :data:`FASTEST`, saying so on stderr, torch otherwise.

Every engine returns the model's output (same keys, float32 tensors on the input's device),
declares ``differentiable = False`` and answers the model's attributes (``config``,
``max_disp``, ...) from the torch model it was made from; ``engine.engine`` and
``engine.precision`` say how it runs. Each engine's speed and accuracy: docs/benchmarks.md,
"Engines and the user-facing call".
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib.util
import sys
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from dicc.devices import autocast
from dicc.errors import UsageError
from dicc.hub import engine_cache
from dicc.hub.contract import StereoAdapter
from dicc.models.dicc.model import DICC
from dicc.models.registry import architecture_of
from dicc.models.stereo import StereoModel
from dicc.precisions import default_engine  # noqa: F401 - the engines' default, read here too
from rdsgen import RDSParams, generate_frame

# engine -> the precisions it runs, the first its default
ENGINES: dict[str, tuple[str, ...]] = {
    "torch": ("fp32", "bf16", "fp16"),
    "compile": ("fp32", "bf16", "fp16"),
    "onnxruntime": ("fp32", "int8"),
    "openvino": ("fp32", "bf16", "int8"),
    "auto": ("fp32", "bf16", "fp16", "int8"),  # what choose_engine picks
}
INSTALL = "pip install 'dicc-stereo[engines]'"
DEFAULT_OPSET = 18  # the dynamo exporter's native opset; onnxruntime >= 1.14 runs it
CALIBRATION_FRAMES = 4
CALIBRATION_SEED = 1  # not the bench's measured pair, which is seed 0

# What engine ``auto`` runs in each precision, and for which registry architectures
# (:func:`dicc.models.registry.architecture_of`): the engine measured faster than the torch
# engine and within 0.05 px EPE of it on that architecture (docs/benchmarks.md, "Engines and
# the user-facing call"). Every other case runs torch.
FASTEST: dict[str, tuple[str, frozenset[str]]] = {
    "fp32": ("onnxruntime", frozenset({"dicc", "dicc-lite", "dicc-unet"})),
    "int8": ("openvino", frozenset({"dicc", "dicc-lite", "dicc-unet"})),
}
# Auto runs torch, not its graph engine, for inputs of more than this many pixels (H x W):
# ONNX Runtime's forward holds its activations, about 1.9 KiB a pixel, where torch's chunked
# matching holds about 0.7 KiB; the disparity range adds little to either. Measured (the peak
# RSS of one forward in a fresh process, dicc-rds-random, fp32, 2 threads, 1000x1500): the
# forward added 2953 MiB at D 66 and 3525 MiB at D 402 to ONNX Runtime's process, 1025 and
# 1152 MiB to torch's. Up to this bound (384x1280 and 540x960 within it) the graph engine's
# forward adds about what torch's does at Middlebury size. OpenVINO's was not measured.
GRAPH_MAX_PIXELS = 600_000
# ... and below this many: ONNX Runtime fp32 against the torch engine, same run (dicc bench,
# dicc-rds-random, 2 threads, docs/benchmarks.md): 1.20x and 1.25x faster at 384x1280 and
# 540x960 (491k and 518k pixels), even at 384x960 (369k) and 320x512 (164k), 0.86x at 384x640
# (246k) and 0.95x at 256x512 (131k): the graph engine pays only between 369k and 491k, and
# its first build (about a minute) only above; Motorcycle (741x500, 370k, padded to the net's
# multiple) stays on torch.
GRAPH_MIN_PIXELS = 450_000
OPT_OUT = "--engine torch or engine='torch'"


def check_engine(engine: str, precision: str) -> None:
    """A one-line UsageError for an unknown engine, a precision it does not run, or a package
    it needs that is not installed (naming the fix); nothing otherwise."""
    if engine not in ENGINES:
        raise UsageError(f"unknown engine {engine!r}: choose from {', '.join(ENGINES)}")
    if precision not in ENGINES[engine]:
        raise UsageError(f"engine {engine} runs {', '.join(ENGINES[engine])}, not "
                         f"{precision!r}: pick one of those")
    for package in _packages(engine, precision):
        if importlib.util.find_spec(package) is None:
            raise UsageError(f"engine {engine} needs the Python package {package}, which is "
                             f"not installed: {INSTALL}")


def _packages(engine: str, precision: str) -> tuple[str, ...]:
    """The optional packages `engine` needs in `precision`."""
    if engine == "onnxruntime":
        return ("onnx", "onnxscript", "onnxruntime")
    if engine == "openvino":
        return ("onnx", "onnxscript", "openvino") + (("nncf",) if precision == "int8" else ())
    return ()


def _optional(package: str) -> ModuleType:
    """Import an optional engine package (the ``engines`` extra) when an engine is made, so
    that importing dicc never pays for OpenVINO or NNCF; one place for all of them."""
    try:
        return importlib.import_module(package)
    except ImportError as err:
        raise UsageError(f"{package} cannot be imported ({err}): {INSTALL}") from None


class Engine(nn.Module):
    """Base of every engine: ``model`` is the torch model it was made from, whose attributes
    it answers; subclasses implement ``forward(left, right)``. No gradient reaches the inputs
    (inference mode, or a graph runtime)."""

    differentiable = False

    def __init__(self, model: nn.Module, engine: str, precision: str) -> None:
        super().__init__()
        self.model, self.engine, self.precision = model, engine, precision

    def __getattr__(self, name: str) -> Any:
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(super().__getattr__("model"), name)

    def extra_repr(self) -> str:
        return f"engine={self.engine}, precision={self.precision}"


def _float_outputs(out: Any, device: torch.device) -> Any:
    """The network's output (a tensor, a dict or a list of them, :mod:`dicc.hub.contract`)
    with its tensors as float32 on `device` (autocast and graphs may give bf16)."""
    if isinstance(out, dict):
        return {key: _float_outputs(value, device) for key, value in out.items()}
    if isinstance(out, list | tuple):
        return type(out)(_float_outputs(value, device) for value in out)
    if isinstance(out, Tensor):
        return out.to(device=device, dtype=torch.float32) if out.is_floating_point() \
            else out.to(device)
    return out


def fastest_options(model: nn.Module) -> nn.Module:
    """`model` (changed in place) in eval mode with the options of the fastest measured
    inference path: chunked matching (memory bounded, and faster than parallel in
    docs/benchmarks.md) and the ``fast`` Matching Net. Models without them (a user's network)
    are left as they are."""
    if isinstance(model, StereoModel):
        fields = {f.name for f in dataclasses.fields(model.config)}
        if "matching_mode" in fields:
            model.matching_mode = "chunked"
        if "matching_impl" in fields:
            model.matching_impl = "fast"
    return model.eval()


def architecture(model: nn.Module) -> str | None:
    """The registry architecture of a project model (``dicc-lite``, ``dicc-unet``, ...), from
    its config; None for any other network."""
    if not isinstance(model, StereoModel):
        return None
    options = dataclasses.asdict(model.config)
    try:
        return architecture_of(options.pop("name"), options)
    except UsageError:
        return None  # a config of a name the registry does not know


def choose_engine(model: nn.Module, precision: str = "fp32",
                  device: torch.device | str | None = None) -> tuple[str, str, str]:
    """What engine ``auto`` runs `model` by in `precision` on `device` (default: where its
    weights are): (engine, precision, why). The engine of :data:`FASTEST` for a project model
    with a checkpoint's weights, on the CPU, of an architecture the table names, where that
    engine's packages are installed; ``torch`` otherwise. UsageError (one line) for a
    precision only graph engines run (int8) where none can."""
    entry = FASTEST.get(precision)
    why = _not_graph(model, precision, device, entry)
    if entry is not None and why is None:
        engine = entry[0]
        missing = [name for name in _packages(engine, precision)
                   if importlib.util.find_spec(name) is None]
        if not missing:
            return engine, precision, (f"{architecture(model)} {precision}: measured faster "
                                       "than torch and as accurate")
        why = f"{engine} needs {', '.join(missing)}, not installed: {INSTALL}"
    if precision not in ENGINES["torch"]:
        fix = "" if "not installed" in why else (
            "; name one: engine='openvino' or 'onnxruntime' (--engine)")
        raise UsageError(f"precision {precision} runs by a graph engine only, and auto "
                         f"picks none: {why}{fix}")
    return "torch", precision, why


def _not_graph(model: nn.Module, precision: str, device: torch.device | str | None,
               entry: tuple[str, frozenset[str]] | None) -> str | None:
    """Why ``auto`` runs `model` by torch whatever is installed; None where :data:`FASTEST`'s
    `entry` applies."""
    name = architecture(model)
    weights = next(iter(model.parameters()), None) if isinstance(model, nn.Module) else None
    if device is None:
        device = "cpu" if weights is None else weights.device
    if name is None:
        return "a network of your own (graph engines only for the measured project models)"
    # load_checkpoint's mark of a checkpoint's weights (fresh ones are not worth a build)
    if weights is None or "checkpoint_info" not in vars(model):
        return f"{name} has no trained weights (only a checkpoint's are built once and kept)"
    if torch.device(device).type != "cpu":
        return f"it runs on {device} (graph engines run on the CPU)"
    if entry is None:
        return f"no engine was measured faster than torch in {precision}"
    if name not in entry[1]:
        return (f"{entry[0]} {precision} was measured on {', '.join(sorted(entry[1]))}, "
                f"not {name}")
    return None


def _note(text: str) -> None:
    """One line on stderr: what ``auto`` chose or met."""
    print(f"dicc: {text}", file=sys.stderr, flush=True)


def _first_line(error: BaseException, limit: int = 200) -> str:
    """`error` as one short line: its type and the first line of its message."""
    lines = str(error).strip().splitlines()
    text = f"{type(error).__name__}: {lines[0] if lines else ''}"
    return text if len(text) <= limit else text[:limit - 3] + "..."


class TorchEngine(Engine):
    """The model under ``torch.inference_mode`` and the precision's autocast: with
    :func:`fastest_options`, the bench's fastest path as one plain call."""

    def __init__(self, model: nn.Module, precision: str = "fp32", engine: str = "torch") -> None:
        super().__init__(fastest_options(model), engine, precision)
        # A plain attribute, not a submodule: state_dict and .to() see the model once.
        object.__setattr__(self, "runner", model)

    def forward(self, left: Tensor, right: Tensor) -> Any:
        """(B, 3, H, W) pair in [0, 1] -> the model's output, its tensors float32."""
        with torch.inference_mode(), autocast(left.device, self.precision):
            out = self.runner(left, right)
        return _float_outputs(out, left.device)


class CompiledEngine(TorchEngine):
    """:class:`TorchEngine` through ``torch.compile`` (`backend`, default inductor), which
    compiles on the first call of each input size. A DICC model runs as a copy whose Feature
    Net, per-chunk Matching Net and Refine Net are compiled apart (:func:`compiled_stages`),
    the chunk loop in Python between them; any other network is compiled whole."""

    def __init__(self, model: nn.Module, precision: str = "fp32",
                 backend: Any = "inductor") -> None:
        super().__init__(model, precision, "compile")
        runner = (compiled_stages(self.model, backend) if isinstance(self.model, DICC)
                  else torch.compile(self.model, backend=backend))
        object.__setattr__(self, "runner", runner)


def compiled_stages(model: DICC, backend: Any = "inductor") -> DICC:
    """A copy of `model` (eval mode) with its Feature Net, Matching Net and Refine Net each
    through ``torch.compile``: the Matching Net on one chunk of shifts, its batch of
    B x chunk pairs dynamic, so that the chunk loop's shorter last chunk does not compile
    again (compiling the whole model traces the loop, and recompiles for each chunk length).
    The Matching Net runs ``split``: the ``fast`` path's first-layer trick without its folded
    copy, whose fused layers break the graph (the compiler fuses batch norm itself)."""
    copy_ = copy.deepcopy(model).eval()
    copy_.matching_impl = "split"
    net = copy_.matching.unet
    per_chunk = torch.compile(net.forward_from_first, backend=backend)

    def forward_from_first(first: Tensor) -> Tensor:
        torch._dynamo.maybe_mark_dynamic(first, 0)  # B x len(chunk) pairs
        return per_chunk(first)

    # Instance attributes over the methods: the copy's modules, its state_dict unchanged.
    net.forward_from_first = forward_from_first
    for stage in (copy_.feature, copy_.refine):
        if stage is not None:
            stage.forward = torch.compile(stage.forward, backend=backend)
    return copy_


def calibration_pairs(height: int, width: int, max_disp: int, count: int = CALIBRATION_FRAMES,
                      seed: int = CALIBRATION_SEED) -> list[tuple[np.ndarray, np.ndarray]]:
    """`count` random-dot stereograms (rdsgen, `seed`, disparities up to 3/4 of `max_disp`
    pixels) as float32 (1, 3, H, W) left and right in [0, 1]: the int8 engines' calibration
    frames."""
    top = max(1.0, 0.75 * max_disp)
    params = RDSParams(height=height, width=width, max_disp=top, min_disp=min(4.0, top / 2),
                       seed=seed)
    pairs = []
    for index in range(count):
        frame = generate_frame(params, index)
        pairs.append(tuple(np.broadcast_to(frame[key].astype(np.float32) / 255,
                                           (1, 3, height, width)).copy()
                           for key in ("left", "right")))
    return pairs


class _Outputs(nn.Module):
    """``model(left, right)`` reduced to a tuple of tensors, in the order of ``keys``."""

    def __init__(self, model: nn.Module, keys: tuple[str, ...]) -> None:
        super().__init__()
        self.model, self.keys = model, keys

    def forward(self, left: Tensor, right: Tensor) -> tuple[Tensor, ...]:
        out = self.model(left, right)
        out = out if isinstance(out, dict) else {"disp": out}
        return tuple(out[key] for key in self.keys)


# The largest height and width a dynamic ONNX graph of export_graph takes (and traces at).
MAX_DYNAMIC_SIDE = 8192


def export_graph(model: nn.Module, keys: Sequence[str], example: tuple[Tensor, Tensor],
                 dynamic: bool = True, opset: int = DEFAULT_OPSET) -> Any:
    """The ONNX program (``torch.onnx.export``, dynamo) of `model` (float32, eval mode) on the
    `example` pair, inputs ``left`` and ``right``, outputs `keys` of its dict; with `dynamic`,
    batch, H and W are free (H, W from the model's ``min_size`` up)."""
    dynamic_shapes = None
    if dynamic:
        low = StereoAdapter(model, "the exported model").min_size
        dims = {0: torch.export.Dim("batch", max=64),
                2: torch.export.Dim("height", min=low, max=MAX_DYNAMIC_SIDE),
                3: torch.export.Dim("width", min=low, max=MAX_DYNAMIC_SIDE)}
        dynamic_shapes = {"left": dims, "right": dims}
    with torch.no_grad(), warnings.catch_warnings():
        # Both inputs share their Dims on purpose; the exporter warns that it noticed.
        warnings.filterwarnings("ignore", message=".*shares the same shape constraints")
        return torch.onnx.export(
            _Outputs(model, tuple(keys)).eval(), example, dynamo=True, opset_version=opset,
            input_names=["left", "right"], output_names=list(keys),
            dynamic_shapes=dynamic_shapes, external_data=False, verbose=False,
        )


def fold_weights(proto: Any) -> bytes:
    """The serialized ONNX `proto` with what it computes from its weights alone (the split
    first layer's masked halves) folded into constants: NNCF quantizes only constant weights
    (OpenVINO's "FakeQuantize on weights was not folded to constant" otherwise), and the
    optimizer's default limit (8192 elements) leaves a 64 x 32 x 3 x 3 weight unfolded."""
    optimizer = _optional("onnxscript.optimizer")
    folded = optimizer.optimize(proto, input_size_limit=1 << 24, output_size_limit=1 << 24)
    return folded.SerializeToString()


class GraphEngine(Engine):
    """An exported graph run by ONNX Runtime or OpenVINO on the CPU: ``run(feed) -> arrays``
    in the order of ``keys``."""

    cpu_only = True

    def __init__(self, model: nn.Module, engine: str, precision: str, keys: tuple[str, ...],
                 run: Any) -> None:
        super().__init__(model, engine, precision)
        self.keys, self.run = keys, run
        self.low = StereoAdapter(model, engine).min_size

    def forward(self, left: Tensor, right: Tensor) -> dict[str, Tensor]:
        """(B, 3, H, W) pair in [0, 1] -> the model's output dict, float32."""
        low = self.low
        if min(left.shape[-2:]) < low:  # a graph cannot raise: check what the model checks
            raise ValueError(f"{self.engine} engine needs images of at least {low} px a side, "
                             f"got {left.shape[-2]}x{left.shape[-1]}: use larger images")
        feed = {"left": left.detach().float().cpu().numpy(),
                "right": right.detach().float().cpu().numpy()}
        values = self.run(feed)
        out = {key: torch.from_numpy(np.asarray(value)) for key, value in
               zip(self.keys, values, strict=True)}
        return _float_outputs(out, left.device)


# What a runner is: the graph's output arrays of a feed of "left" and "right" arrays.
Run = Callable[[dict[str, np.ndarray]], list[np.ndarray]]


class AutoEngine(Engine):
    """``auto``'s engine where its graph engine was measured faster on some input sizes only:
    the graph engine (made by ``build``, from the engine cache or built, on the first input
    of ``low``-``high`` pixels, H x W) for inputs in that band, the torch engine for the rest
    (:data:`GRAPH_MIN_PIXELS`: slower below; :data:`GRAPH_MAX_PIXELS`: torch's chunked
    matching bounds the memory above). A build that fails runs torch from then on, with a
    one-line note. ``engine`` says what has run so far (``torch``, the graph engine, or both
    joined by ``+``; before any call the graph engine's name)."""

    def __init__(self, model: nn.Module, engine: str, precision: str,
                 build: Callable[[], Engine], low: int | None = None,
                 high: int | None = None) -> None:
        super().__init__(model, engine, precision)
        self.graph_engine, self.build = engine, build
        self.low = GRAPH_MIN_PIXELS if low is None else low
        self.high = GRAPH_MAX_PIXELS if high is None else high
        self.failed, self.ran = False, []
        # Plain attributes, not submodules: state_dict and .to() see the model once.
        object.__setattr__(self, "eager", TorchEngine(model, precision))
        object.__setattr__(self, "graph", None)

    def _runner(self, height: int, width: int) -> Engine:
        if self.failed or not self.low <= height * width <= self.high:
            return self.eager
        if self.graph is None:
            try:
                # The first input may come inside a caller's inference mode (dicc eval's),
                # where the export's copy of the model would be made of inference tensors.
                with torch.inference_mode(False):
                    object.__setattr__(self, "graph", self.build())
            except Exception as err:  # noqa: BLE001 - any failure of export or build: torch
                self.failed = True
                _note(f"{self.graph_engine} could not build the model ({_first_line(err)}): "
                      "running torch")
                return self.eager
        return self.graph

    def forward(self, left: Tensor, right: Tensor) -> dict[str, Tensor]:
        """(B, 3, H, W) pair in [0, 1] -> the model's output dict, float32."""
        runner = self._runner(*left.shape[-2:])
        name = "torch" if runner is self.eager else self.graph_engine
        if name not in self.ran:
            self.ran.append(name)
            self.engine = "+".join(self.ran)
        return runner(left, right)


def _onnxruntime_files(graph: bytes, precision: str, calibration: list,
                       scratch: Path) -> dict[str, bytes]:
    """What ONNX Runtime's session is built from: ``model.onnx``, `graph` itself, or for int8
    its convolutions statically quantized (QDQ, per-channel weights, activation ranges from
    `calibration`), made in the folder `scratch`."""
    if precision != "int8":
        return {"model.onnx": graph}
    quantization = _optional("onnxruntime.quantization")
    source, target = scratch / "fp32.onnx", scratch / "int8.onnx"
    source.write_bytes(graph)
    quantization.quantize_static(
        str(source), str(target), _Calibration(calibration),
        quant_format=quantization.QuantFormat.QDQ, per_channel=True,
        op_types_to_quantize=["Conv"], activation_type=quantization.QuantType.QInt8,
        weight_type=quantization.QuantType.QInt8)
    return {"model.onnx": target.read_bytes()}


def _onnxruntime_runner(folder: Path, precision: str) -> Run:
    """ONNX Runtime's CPU session of ``folder/model.onnx`` (either precision) -> run(feed)."""
    ort = _optional("onnxruntime")
    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()  # as torch's, for a fair comparison
    session = ort.InferenceSession(str(folder / "model.onnx"), options,
                                   providers=["CPUExecutionProvider"])
    return lambda feed: session.run(None, feed)


class _Calibration:
    """ONNX Runtime's CalibrationDataReader over (left, right) pairs."""

    def __init__(self, pairs: list) -> None:
        self.pairs = iter(pairs)

    def get_next(self) -> dict[str, np.ndarray] | None:
        pair = next(self.pairs, None)
        return None if pair is None else {"left": pair[0], "right": pair[1]}


# OpenVINO operation types NNCF would quantize besides the convolutions.
_NOT_QUANTIZED = ("MatMul", "Add", "Multiply", "Subtract", "Divide", "Interpolate", "ReduceSum",
                  "ReduceMax", "Softmax", "Concat")


def _openvino_files(graph: bytes, precision: str, calibration: list,
                    scratch: Path) -> dict[str, bytes]:
    """What OpenVINO compiles: ``model.onnx``, `graph` itself, or for int8 the NNCF
    post-training quantization of its convolutions (mixed preset, on `calibration`) as
    OpenVINO's ``model.xml`` and ``model.bin``, made in the folder `scratch`."""
    if precision != "int8":
        return {"model.onnx": graph}
    ov, nncf = _optional("openvino"), _optional("nncf")
    path = scratch / "model.onnx"
    path.write_bytes(graph)
    network = ov.Core().read_model(str(path))
    dataset = nncf.Dataset(calibration, lambda pair: {"left": pair[0], "right": pair[1]})
    # As for ONNX Runtime, only the convolutions (the work): quantizing NNCF's default set
    # too (the soft-argmin's products and sums, the upsampling) moved DICC's disparity by
    # 0.88 px on average against 0.03 px, at the same speed (96x192, D 24, dicc-rds).
    others = nncf.IgnoredScope(types=list(_NOT_QUANTIZED), validate=False)
    network = nncf.quantize(network, dataset, subset_size=len(calibration),
                            preset=nncf.QuantizationPreset.MIXED, ignored_scope=others)
    ov.save_model(network, str(scratch / "model.xml"), compress_to_fp16=False)
    return {name: (scratch / name).read_bytes() for name in ("model.xml", "model.bin")}


def _openvino_runner(folder: Path, precision: str) -> Run:
    """OpenVINO's CPU compiled model of the files of :func:`_openvino_files` in `folder`
    (fp32 forced: on AMX CPUs OpenVINO's default is bf16) -> run(feed)."""
    ov = _optional("openvino")
    core = ov.Core()
    quantized = folder / "model.xml"
    network = core.read_model(str(quantized if quantized.is_file() else folder / "model.onnx"))
    hint = {"bf16": "bf16"}.get(precision, "f32")  # int8 runs its unquantized ops in f32
    compiled = core.compile_model(network, "CPU", {
        "INFERENCE_PRECISION_HINT": hint, "INFERENCE_NUM_THREADS": torch.get_num_threads()})
    request = compiled.create_infer_request()
    outputs = compiled.outputs

    def run(feed: dict[str, np.ndarray]) -> list[np.ndarray]:
        result = request.infer(feed)
        return [result[port] for port in outputs]

    return run


# graph engine -> (the files its runner is built from, the runner of a folder of them)
_RUNTIMES = {"onnxruntime": (_onnxruntime_files, _onnxruntime_runner),
             "openvino": (_openvino_files, _openvino_runner)}


def build_runtime(engine: str, graph: bytes, precision: str, calibration: list,
                  folder: Path) -> Run:
    """`engine`'s runner (``onnxruntime`` or ``openvino``) of the ONNX `graph` in `precision`,
    int8 calibrated on `calibration` ((left, right) float32 (1, 3, H, W) arrays), its files
    made and written in the existing `folder`."""
    files, runner = _RUNTIMES[engine]
    for name, data in files(graph, precision, calibration, folder).items():
        (folder / name).write_bytes(data)
    return runner(folder, precision)


# The options the graph engines set on their copy of a project model: chunked matching (the
# export's memory bound) and the ``split`` Matching Net (the folded copy of ``fast`` is Python
# bookkeeping the exporter cannot trace; split runs the same first-layer trick, and the graph
# runtimes fold batch norm themselves).
_GRAPH_OPTIONS = {"matching_mode": "chunked", "matching_impl": "split"}


def _graph_options(model: nn.Module) -> dict[str, Any]:
    """The entries of :data:`_GRAPH_OPTIONS` that `model`'s config has."""
    if not isinstance(model, StereoModel):
        return {}
    fields = {f.name for f in dataclasses.fields(model.config)}
    return {key: value for key, value in _GRAPH_OPTIONS.items() if key in fields}


def _cache_key(model: nn.Module, engine: str, precision: str, example_shape: tuple[int, int],
               calibration: list | None) -> str | None:
    """The engine cache's key of `model` built so (:func:`dicc.hub.engine_cache.engine_key`);
    None for a network it cannot key."""
    recipe: dict[str, Any] = {"example": list(example_shape), "opset": DEFAULT_OPSET,
                              "calibration": None}
    if precision == "int8":
        if calibration is None:
            recipe["calibration"] = {"frames": CALIBRATION_FRAMES, "seed": CALIBRATION_SEED,
                                     "max_disp": _declared(model).max_disp or 48}
        else:
            digest = hashlib.sha256()
            for array in (array for pair in calibration for array in pair):
                digest.update(np.ascontiguousarray(array, np.float32).tobytes())
            recipe["calibration"] = {"given": digest.hexdigest()}
    return engine_cache.engine_key(model, _graph_options(model), engine, precision, recipe,
                                   _packages(engine, precision))


def _declared(model: nn.Module) -> StereoAdapter:
    return StereoAdapter(model, type(model).__name__)


def compile_engine(model: nn.Module, engine: str = "torch", precision: str = "fp32",
                   example_shape: tuple[int, int] = (96, 192),
                   calibration: list | None = None, cache: bool = True, *,
                   choice: tuple[str, str, str] | None = None) -> Engine:
    """`model` (a project stereo model or any torch network with the output dict) run by
    `engine` in `precision`; ``example_shape`` (H, W pixels) is the export's example and the
    int8 calibration size, ``calibration`` overrides the calibration pairs (float32
    (1, 3, H, W) arrays, :func:`calibration_pairs`). ``torch`` and ``compile`` change `model`
    in place (:func:`fastest_options`); the graph engines export a copy, and with `cache`
    keep what they build in the engine cache (:mod:`dicc.hub.engine_cache`) and take it from
    there the next time. ``auto``: the engine :func:`choose_engine` picks (``choice``: its
    answer for `model` in `precision`, where the caller has asked it already)."""
    check_engine(engine, precision)
    if engine == "auto":
        return _auto(model, precision, example_shape, calibration, cache,
                     choice or choose_engine(model, precision))
    if engine == "torch":
        return TorchEngine(model, precision)
    if engine == "compile":
        return CompiledEngine(model, precision)
    _check_graph(model, engine, precision)
    key = _cache_key(model, engine, precision, example_shape, calibration) if cache else None
    return _graph_engine(model, engine, precision, example_shape, calibration, key)


def _check_graph(model: nn.Module, engine: str, precision: str) -> None:
    """UsageError (one line) where graph `engine` cannot export `model` in `precision`: a
    network without weights, or a package of the engine that cannot be imported."""
    declared = _declared(model)
    if declared.cpu_only or not any(True for _ in model.parameters()):
        name = model.config.name if isinstance(model, StereoModel) else type(model).__name__
        raise UsageError(f"engine {engine} exports a torch network with weights; {name} has "
                         "none: use --engine torch")
    for package in _packages(engine, precision):
        _optional(package)  # a broken install fails here, before the minutes of exporting


def _graph_engine(model: nn.Module, engine: str, precision: str, example_shape: tuple[int, int],
                  calibration: list | None, key: str | None) -> GraphEngine:
    """`model` run by graph `engine` (checked by :func:`_check_graph`): the engine cache's
    entry `key` where there is one, else exported and built, and kept under `key` (None: not
    kept, :func:`_cache_key`)."""
    if key is not None and (cached := _from_cache(model, engine, precision, key)) is not None:
        return cached
    source = fastest_options(copy.deepcopy(model)).float()
    for option, value in _graph_options(source).items():
        setattr(source, option, value)
    height, width = example_shape
    generator = torch.Generator().manual_seed(0)
    example = tuple(torch.rand(1, 3, height, width, generator=generator) for _ in range(2))
    with torch.no_grad():
        first = source(*example)
    keys = tuple(first) if isinstance(first, dict) else ("disp",)
    graph = fold_weights(export_graph(source, keys, example).model_proto)
    if calibration is None and precision == "int8":
        calibration = calibration_pairs(height, width, _declared(model).max_disp or 48)
    files, runner = _RUNTIMES[engine]
    with tempfile.TemporaryDirectory(prefix="dicc-engine-") as scratch:
        made = files(graph, precision, calibration or [], Path(scratch))
        folder = None if key is None else _to_cache(key, made, engine, precision, keys)
        if folder is None:
            folder = Path(scratch) / "entry"
            folder.mkdir()
            for name, data in made.items():
                (folder / name).write_bytes(data)
        run = runner(folder, precision)
    return GraphEngine(model, engine, precision, keys, run)


def _from_cache(model: nn.Module, engine: str, precision: str, key: str) -> GraphEngine | None:
    """The engine cache's `engine` of `model` under `key`; None where there is none, or where
    the entry cannot be read (removed, with a one-line warning, to be built again)."""
    try:
        found = engine_cache.lookup(key)
        if found is None:
            return None
        folder, entry = found
        run = _RUNTIMES[engine][1](folder, precision)
        return GraphEngine(model, engine, precision, tuple(entry["keys"]), run)
    except Exception as err:  # noqa: BLE001 - any damage to an entry means: build it again
        print(f"dicc: warning: the cached {engine} engine {engine_cache.cache_root() / key} "
              f"cannot be read ({_first_line(err)}): building it again", file=sys.stderr)
        engine_cache.discard(key)
        return None


def _to_cache(key: str, files: dict[str, bytes], engine: str, precision: str,
              keys: tuple[str, ...]) -> Path | None:
    """Store a built engine's `files` as the cache entry `key`; its folder, or None (and a
    one-line warning) where the cache cannot be written."""
    entry = {"engine": engine, "precision": precision, "keys": list(keys),
             "versions": engine_cache.versions(_packages(engine, precision))}
    try:
        return engine_cache.store(key, files, entry)
    except (OSError, UsageError) as err:
        print(f"dicc: warning: cannot keep the {engine} engine in the engine cache "
              f"{engine_cache.cache_root()} ({_first_line(err)}): it is built again next time; "
              "set DICC_CACHE_DIR to a writable folder", file=sys.stderr)
        return None


def _auto(model: nn.Module, precision: str, example_shape: tuple[int, int],
          calibration: list | None, cache: bool, choice: tuple[str, str, str]) -> Engine:
    """`model` run by the engine :func:`choose_engine` picks (its answer `choice`), saying so
    on stderr where that is a graph engine: in fp32 an :class:`AutoEngine` (the graph engine
    in its band of input sizes, built at the first input there; torch for the rest and where
    the build fails), in int8, which torch does not run, the graph engine at every size (a
    failed build: a UsageError naming it)."""
    engine, precision, why = choice
    if engine == "torch":
        return TorchEngine(model, precision)
    banded = precision in ENGINES["torch"]
    when = "at the first such input" if banded else "now"
    key = _cache_key(model, engine, precision, example_shape, calibration) if cache else None
    place = engine_cache.cache_root()
    if key is not None and (place / key).is_dir():
        kept = f"its build is read from the engine cache {place}"
    elif key is not None:
        kept = f"it is built {when}, once (about a minute), and kept in the engine cache {place}"
    else:
        kept = f"it is built {when} (about a minute)"

    def build() -> Engine:
        # The key worded the note above: the hash over every weight is not taken twice.
        _check_graph(model, engine, precision)
        return _graph_engine(model, engine, precision, example_shape, calibration, key)

    if not banded:
        _note(f"running {engine} {precision} (engine auto; {why}); {kept}; opt out: {OPT_OUT}")
        try:
            return build()
        except Exception as err:  # noqa: BLE001 - any failure of export or build
            raise UsageError(f"engine {engine} could not build the model in {precision} "
                             f"({_first_line(err)}); try another engine (--engine)") from None
    _note(f"running {engine} {precision} for inputs of {GRAPH_MIN_PIXELS:,}-"
          f"{GRAPH_MAX_PIXELS:,} pixels and torch for the rest (engine auto; {why} there); "
          f"{kept}; opt out: {OPT_OUT}")
    return AutoEngine(model, engine, precision, build)
