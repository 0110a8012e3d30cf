"""Where and in which precision a model runs: the one rule for ``--device`` and ``--precision``.

Every tool (train, eval, predict, report, bench) picks its device and its autocast dtype here
(the names of the precisions and their check are torch-free, in dicc.precisions),
so that ``auto``, ``cuda`` and ``bf16`` mean the same thing everywhere.
"""

from __future__ import annotations

import functools
import re
from contextlib import AbstractContextManager, nullcontext

import torch

from dicc.errors import UsageError
from dicc.precisions import check_precision

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
_DEVICE = re.compile(r"(auto|cpu|cuda(:\d+)?)")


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


def synchronize(device: torch.device) -> None:
    """Wait for `device`'s queued work (timings and memory probes end when the GPU is done)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
