"""Where and in which precision a model runs: the one rule for ``--device`` and ``--precision``.

Every tool (train, eval, predict, report, bench) picks its device and its autocast dtype here
(the names of the precisions and their check are torch-free, in dicc.precisions),
so that ``auto``, ``cuda`` and ``bf16`` mean the same thing everywhere.
"""

from __future__ import annotations

import functools
import platform
import re
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path

import torch

from dicc.errors import UsageError
from dicc.precisions import check_precision

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
_DEVICE = re.compile(r"(auto|cpu|cuda(:\d+)?)")
# The CPU features that decide which kernels and precisions run fast, as /proc/cpuinfo names
# them: a sidecar that records them tells why two machines' minutes differ.
_CPU_FEATURES = ("avx2", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16", "amx_int8")


def pick_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` -> this process's local GPU."""
    if not isinstance(name, str) or not _DEVICE.fullmatch(name):
        raise UsageError(f"unknown device {name!r}: use cpu, cuda, cuda:N or auto")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UsageError(f"device {name!r}: torch sees no CUDA GPU; use --device cpu")
        return torch.device(name if ":" in name else f"cuda:{local_rank}")
    return torch.device(name)


@functools.cache  # the CPU does not change under a running process
def cpu_bf16_supported() -> bool:
    """True where oneDNN runs bf16 convolutions on this CPU (AVX-512 BW, VL and DQ, or
    AVX-NE-CONVERT); elsewhere bf16 autocast fails inside the first convolution."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch without the probe: let oneDNN decide
        return True


def autocast(device: torch.device, precision: str) -> AbstractContextManager:
    """The autocast context of `precision` on `device` (a no-op for fp32)."""
    if check_precision(precision) == "fp32":
        return nullcontext()
    if precision == "fp16" and device.type != "cuda":
        raise UsageError("precision fp16 needs a CUDA device; on the CPU use bf16")
    if precision == "bf16" and device.type == "cpu" and not cpu_bf16_supported():
        raise UsageError("precision bf16 needs a CPU with AVX-512 (BW, VL, DQ) or "
                         "AVX-NE-CONVERT for its convolutions, and this one has neither: "
                         "use fp32")
    return torch.autocast(device.type, dtype=DTYPES[precision])


def _cpu_model_and_flags() -> tuple[str, set[str]]:
    """The CPU's model name and feature flags from /proc/cpuinfo (Linux); elsewhere the
    platform's processor string and no flags."""
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return platform.processor() or platform.machine() or "unknown CPU", set()
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or platform.machine()
    return name or "unknown CPU", set(fields.get("flags", "").split())


def describe(device: torch.device) -> str:
    """What `device` is, in one line for a checkpoint's sidecar: the GPU's name, or the CPU's
    model, torch's thread count, the features of :data:`_CPU_FEATURES` it has and the kernels
    torch picked; with torch's version. E.g. ``AMD EPYC CPU, 2 threads, avx2 avx512f
    avx512_bf16 (torch kernels AVX512), torch 2.13.0+cpu``."""
    if device.type == "cuda":
        return (f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda}), "
                f"torch {torch.__version__}")
    name, flags = _cpu_model_and_flags()
    if flags:
        features = " ".join(f for f in _CPU_FEATURES if f in flags) or "no AVX2"
    else:
        features = "features unknown"
    kernels = torch.backends.cpu.get_cpu_capability()
    return (f"{name} CPU, {torch.get_num_threads()} threads, {features} "
            f"(torch kernels {kernels}), torch {torch.__version__}")


def synchronize(device: torch.device) -> None:
    """Wait for `device`'s queued work (timings and memory probes end when the GPU is done)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
