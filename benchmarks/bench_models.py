"""Every model side by side: the same as `dicc bench`, for running from a checkout.

    python benchmarks/bench_models.py                       # the full table (quiet machine!)
    python benchmarks/bench_models.py --quick               # smoke run
    python benchmarks/bench_models.py --json out/bench.json --markdown docs/benchmarks.md

All options: `dicc bench --help`. The measuring code lives in the package (dicc.bench.run,
dicc.bench.measure, dicc.bench.report) so that the installed command has it too.
"""

from __future__ import annotations

import sys

from dicc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
