"""The precisions every tool accepts, checked without importing torch (so that building the
command line, ``dicc --help`` and config validation stay fast); dicc.devices maps them to
torch dtypes and autocast contexts."""

from __future__ import annotations

from dicc.errors import UsageError

PRECISIONS = ("fp32", "bf16", "fp16")


def check_precision(precision: str) -> str:
    """`precision` if it is one of :data:`PRECISIONS`; a one-line UsageError otherwise."""
    if precision not in PRECISIONS:
        raise UsageError(f"unknown precision {precision!r}: choose from {', '.join(PRECISIONS)}")
    return precision
