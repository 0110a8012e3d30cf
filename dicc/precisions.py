"""The precisions every tool accepts, checked without importing torch (so that building the
command line, ``dicc --help`` and config validation stay fast); dicc.devices maps them to
torch dtypes and autocast contexts. Also the engines' names and the default engine of the
plain calls, read the same way (dicc.hub.engines runs them)."""

from __future__ import annotations

import os

from dicc.errors import UsageError

PRECISIONS = ("fp32", "bf16", "fp16")
# The keys of dicc.hub.engines.ENGINES, in its order (tests/dicc/hub keeps them the same).
ENGINE_NAMES = ("torch", "compile", "onnxruntime", "openvino", "auto")
ENGINE_VARIABLE = "DICC_ENGINE"  # the default engine of the plain calls (default auto)


def default_engine() -> str:
    """The engine of the calls that name none (``load_pretrained(name, precision=...)``,
    ``dicc eval/predict`` without ``--engine``): ``$DICC_ENGINE``, default ``auto``; a
    one-line UsageError for a value that is no engine."""
    value = os.environ.get(ENGINE_VARIABLE, "").strip() or "auto"
    if value not in ENGINE_NAMES:
        raise UsageError(f"{ENGINE_VARIABLE}={value!r} is not an engine: set it to one of "
                         f"{', '.join(ENGINE_NAMES)}, or unset it")
    return value


def check_precision(precision: str) -> str:
    """`precision` if it is one of :data:`PRECISIONS`; a one-line UsageError otherwise."""
    if precision not in PRECISIONS:
        raise UsageError(f"unknown precision {precision!r}: choose from {', '.join(PRECISIONS)}")
    return precision
