"""Shared by every test: torch threads per pytest-xdist worker, and the torch engine as the
default of the plain calls. (At the root, not in tests/: a conftest there would put tests/ on
sys.path, where tests/rdsgen would hide the package.)"""

from __future__ import annotations

import os

# The plain calls (load_pretrained(..., precision=...), dicc eval/predict without --engine)
# would otherwise export and build a graph engine (about a minute) in every test that makes
# one; the tests of engine auto set DICC_ENGINE themselves.
os.environ.setdefault("DICC_ENGINE", "torch")

# `make test` runs the suite in parallel worker processes (pytest-xdist, -n auto). Each would
# otherwise start one torch thread per core, workers x cores threads fighting for the cores.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    import torch  # only here: a run in one process (or of rdsgen's tests alone) needs none

    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _WORKERS))
