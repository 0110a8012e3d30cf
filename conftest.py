"""Shared by every test: torch threads per pytest-xdist worker. (At the root, not in tests/:
a conftest there would put tests/ on sys.path, where tests/rdsgen would hide the package.)"""

from __future__ import annotations

import os

# `make test` runs the suite in parallel worker processes (pytest-xdist, -n auto). Each would
# otherwise start one torch thread per core, workers x cores threads fighting for the cores.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    import torch  # only here: a run in one process (or of rdsgen's tests alone) needs none

    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _WORKERS))
