"""What one benchmark measurement does (dicc.bench.run runs each in a fresh process).

:func:`measure` times one model at one size and precision: median latency over ``repeats``
runs after ``warmup`` runs (CUDA synchronised around each), peak memory (the process's RSS
high-water mark on the CPU, which is only the measurement's own in a fresh process;
``torch.cuda.max_memory_allocated`` on a GPU), parameters, FLOPs (PyTorch's flop counter, on
one more eager run) and, for cost-volume models, the time and FLOPs of ``matching_cost``
alone; with an ``engine`` (dicc.hub.engines) the model is run by it instead, called plainly
as a user calls it. :func:`measure_peak` times the kernels that bound the matching net, a 3x3 conv
64 -> 48 channels and a square GEMM, for the machine's achievable GFLOP/s.
"""

from __future__ import annotations

import resource
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from dicc import devices
from dicc.devices import DTYPES, synchronize
from dicc.evaluation.scoring.flops import flop_counter
from dicc.evaluation.scoring.metrics import NONFINITE, compute, nonfinite_warning
from dicc.hub.checkpoint import read_weights, state_mismatch
from dicc.hub.contract import StereoAdapter
from dicc.hub.engines import compile_engine
from dicc.hub.resolve import LoadedModel, resolve_model, wrap_model
from dicc.models.layers import count_parameters
from dicc.models.registry import build_model
from dicc.models.stereo import round_max_disp


@dataclass(frozen=True)
class Task:
    """One measurement: case ``label`` = model ``name`` with ``options``, at height x width
    pixels and ``max_disp`` pixels; ``inputs`` is the .npz holding the pair (uint8 left and
    right, (H, W)); ``output`` (if set) receives the disparity (H, W) float32 as .npy."""

    label: str
    name: str
    options: dict[str, Any]
    height: int
    width: int
    max_disp: int
    precision: str = "fp32"
    device: str = "cpu"
    threads: int | None = None
    repeats: int = 5
    warmup: int = 1
    inputs: str = ""
    output: str = ""
    checkpoint: str = ""
    count_flops: bool = True
    isolated: bool = True
    compile: str = ""  # torch.compile mode, "" for eager
    spec: str = ""  # a --model spec (dicc.hub.resolve) instead of a registry name + options
    engine: str = ""  # a dicc.hub.engines engine ("": the bench's eager call)
    accuracy: str = ""  # the .npz of accuracy frames (dicc.bench.run.save_accuracy_frames)


def set_threads(threads: int | None) -> None:
    """The measuring process's intra-op threads (torch and OpenCV); None leaves defaults."""
    if threads:
        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)


def time_calls(fn: Callable[[], Any], repeats: int, warmup: int, device: torch.device
               ) -> list[float]:
    """Seconds of each of ``repeats`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        synchronize(device)
        start = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - start)
    return times


def rss_peak_mib() -> float:
    """High-water mark of this process's resident memory, MiB (ru_maxrss is KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def accuracy(call: Callable[[torch.Tensor, torch.Tensor], dict[str, torch.Tensor]], path: str,
             max_disp: int) -> dict[str, float]:
    """Mean EPE (pixels) and bad-3 (percent) of ``call(left, right)`` over the frames of
    dicc.bench.run.save_accuracy_frames, scored as ``dicc eval`` scores them
    (dicc.evaluation.scoring.metrics: a NaN or inf prediction is wrong, EPE inf), and ``nonfinite``,
    the scored pixels predicted NaN or inf over all frames."""
    scores = []
    with np.load(path) as data:
        for left, right, disp, valid in zip(data["left"], data["right"], data["disp"],
                                            data["valid"], strict=True):
            pair = [torch.from_numpy(view).float().div(255).expand(1, 3, *view.shape)
                    .contiguous() for view in (left, right)]
            pred = call(*pair)["disp"][0].float().cpu().numpy()
            scores.append(compute(pred, disp, valid, max_disp))
    means = {key: float(np.mean([s[key] for s in scores])) for key in ("epe", "bad_3")}
    return {**means, NONFINITE: sum(s[NONFINITE] for s in scores)}


def load_pair(path: str, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The bench pair of ``path`` as (1, 3, H, W) float32 in [0, 1] on ``device``."""
    with np.load(path) as data:
        pair = [torch.from_numpy(data[key]).float().div(255) for key in ("left", "right")]
    return tuple(t.expand(1, 3, *t.shape).contiguous().to(device) for t in pair)


def build(task: Task, device: torch.device) -> tuple[LoadedModel, int, str]:
    """The model of ``task`` in eval mode on ``device``, its parameter count and its weights:
    the checkpoint's (its path) when they fit its architecture (same tensors, same shapes),
    else seed-0 weights (``seed 0``)."""
    torch.manual_seed(0)
    if task.spec:
        loaded = resolve_model(task.spec, round_max_disp(task.max_disp), device)
        return loaded, count_parameters(loaded.model), task.spec
    # As in ``dicc eval``: D = 64 searches 66 px, the next multiple of the 1/3 grid.
    model = build_model(task.name, max_disp=round_max_disp(task.max_disp), **task.options)
    weights = "seed 0"
    if task.checkpoint:
        state = read_weights(task.checkpoint)
        if not state_mismatch(model, state):
            model.load_state_dict(state)
            weights = task.checkpoint
    return wrap_model(model, task.label, "registry", device), count_parameters(model), weights


class _MatchingProbe:
    """Wraps ``model.matching_cost`` to time each call (and read a flop counter around it)."""

    def __init__(self, model: Any, device: torch.device) -> None:
        self.inner, self.device = model.matching_cost, device
        self.seconds: list[float] = []
        self.counter: FlopCounterMode | None = None
        self.flops = 0

    def __call__(self, *args: Any) -> torch.Tensor:
        before = self.counter.get_total_flops() if self.counter else 0
        synchronize(self.device)
        start = time.perf_counter()
        cost = self.inner(*args)
        synchronize(self.device)
        self.seconds.append(time.perf_counter() - start)
        if self.counter:
            self.flops += self.counter.get_total_flops() - before
        return cost


def measure(task: Task) -> dict[str, Any]:
    """Run ``task``; return its row (see dicc.bench.run for the keys)."""
    set_threads(task.threads)
    device = torch.device(task.device)  # the row's device: CPU-only models already on "cpu"
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed sizes: let cuDNN pick its fastest conv
        torch.cuda.reset_peak_memory_stats(device)
    left, right = load_pair(task.inputs, device)
    loaded, params, weights = build(task, device)
    model, capabilities = loaded.model, loaded.capabilities
    learned = params > 0
    eager = task.engine in ("", "torch")  # the model's own Python code runs (probe, flops)
    autocast = devices.autocast(device, task.precision if learned and eager else "fp32")
    probe = None
    if capabilities.matching_cost and not task.compile and eager:
        probe = _MatchingProbe(model, device)
        model.matching_cost = probe
    baseline = rss_peak_mib()
    compile_s = None
    if task.engine:
        start = time.perf_counter()
        engine = StereoAdapter(
            # As the user's call builds it (its example size and calibration), uncached:
            # the build is measured, not the engine cache.
            compile_engine(model, task.engine, task.precision, cache=False),
            task.label, capabilities.max_disp)
        engine(left, right)
        compile_s = time.perf_counter() - start
        if probe:
            probe.seconds.clear()  # the build's call is not one of the timed ones

        def call(left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
            return engine(left, right)  # as a user calls it: the engine owns its modes
    else:
        runner = torch.compile(loaded.built.adapter, mode=task.compile) if task.compile \
            else loaded

        def call(left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
            with torch.no_grad(), autocast:
                return runner(left, right)

    def forward() -> dict[str, torch.Tensor]:
        return call(left, right)

    if task.compile:
        compile_s = time_calls(forward, 1, 0, device)[0]
    seconds = time_calls(forward, task.repeats, task.warmup, device)
    if probe:
        probe.seconds = probe.seconds[task.warmup:]
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2**20
    else:
        peak = rss_peak_mib() if task.isolated else None
    latency = statistics.median(seconds)
    row: dict[str, Any] = {
        "latency_ms": 1e3 * latency, "latency_min_ms": 1e3 * min(seconds), "fps": 1 / latency,
        "peak_mib": peak, "baseline_mib": baseline if device.type == "cpu" else None,
        "params": params, "weights": weights if params else None, "compile_s": compile_s,
        "device": str(device),
        "searched_disp": capabilities.max_disp,
    }
    if probe and probe.seconds:
        row["matching_ms"] = 1e3 * statistics.median(probe.seconds)
    if learned and task.count_flops and eager:
        counter = flop_counter()
        if probe:
            probe.counter = counter
        with counter, torch.no_grad(), autocast:
            out = loaded(left, right)
        row["gflops"] = counter.get_total_flops() / 1e9
        if probe:
            row["matching_gflops"] = probe.flops / 1e9
    else:
        out = forward()
    if task.output:
        np.save(task.output, out["disp"][0].float().cpu().numpy())
    if task.accuracy:
        row.update(accuracy(call, task.accuracy, task.max_disp))
        if line := nonfinite_warning(task.label, row[NONFINITE]):
            row["warning"] = line  # said when the row is reported; the scores count it
    return row


def peak_kernels(quick: bool, device: torch.device) -> dict[str, Callable[[torch.dtype], tuple]]:
    """name -> make(dtype) -> (call, flops): the kernels that bound the matching net."""
    small = quick or device.type == "cpu"
    conv_shape = (1, 64, 64, 128) if quick else (4, 64, 128, 432) if small else (16, 64, 128, 432)
    gemm = 512 if quick else 2048 if small else 8192

    def conv(memory_format: torch.memory_format) -> Callable[[torch.dtype], tuple]:
        def make(dtype: torch.dtype) -> tuple:
            x = torch.randn(conv_shape, device=device, dtype=dtype)
            x = x.contiguous(memory_format=memory_format)
            w = torch.randn(48, 64, 3, 3, device=device, dtype=dtype)
            w = w.contiguous(memory_format=memory_format)
            batch, _, height, width = conv_shape
            return (lambda: F.conv2d(x, w, padding=1)), 2 * 9 * 64 * 48 * batch * height * width
        return make

    def matmul(dtype: torch.dtype) -> tuple:
        a, b = (torch.randn(gemm, gemm, device=device, dtype=dtype) for _ in range(2))
        return (lambda: a @ b), 2 * gemm**3

    return {"conv3x3 64->48 nchw": conv(torch.contiguous_format),
            "conv3x3 64->48 nhwc": conv(torch.channels_last), f"gemm {gemm}^3": matmul}


def measure_peak(device: str, precisions: list[str], threads: int | None, quick: bool,
                 repeats: int = 3) -> list[dict[str, Any]]:
    """GFLOP/s of each peak kernel in each precision (median of ``repeats`` after warm-up)."""
    set_threads(threads)
    dev = torch.device(device)
    rows = []
    for precision in precisions:
        for kernel, make in peak_kernels(quick, dev).items():
            call, flops = make(DTYPES[precision])
            with torch.no_grad():
                seconds = statistics.median(time_calls(call, repeats, 1, dev))
            rows.append({"kernel": kernel, "precision": precision, "device": str(dev),
                         "gflops_per_s": flops / seconds / 1e9})
    return rows


def save_pair(left: np.ndarray, right: np.ndarray, path: Path) -> None:
    """Write a uint8 (H, W) pair for :func:`load_pair`."""
    np.savez(path, left=left, right=right)
