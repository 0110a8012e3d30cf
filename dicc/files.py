"""Writing files so that an interrupted or failed write never replaces a good one."""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dicc.errors import UsageError

# mkstemp creates files readable by their owner only; what we write gets the usual mode.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(
    path: str | Path,
    write: Callable[[io.BufferedWriter], None],
    error: type[UsageError] = UsageError,
) -> Path:
    """Call ``write(file)`` on a temporary file beside `path`, then move it onto `path`.

    Raises `error` (a UsageError) when the folder cannot be written; the old `path` stays as it was.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise error(f"cannot write {path}: {err.strerror}; choose a writable folder") from None
    try:
        with os.fdopen(fd, "wb") as handle:
            os.fchmod(handle.fileno(), 0o666 & ~_UMASK)
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def jsonable(value: Any) -> Any:
    """`value` with tuples as lists, tensors and numpy scalars as numbers, NaN/inf as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "item") and callable(value.item):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def write_json(path: str | Path, data: dict[str, Any]) -> Path:
    """Atomically write `data` as indented JSON."""
    text = json.dumps(jsonable(data), indent=2, sort_keys=False) + "\n"
    return atomic_write(path, lambda f: f.write(text.encode()))
