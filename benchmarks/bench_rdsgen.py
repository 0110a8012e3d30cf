"""Frames per second of `rdsgen` at the default frame size, HDF5 writing included.

    python benchmarks/bench_rdsgen.py                 # 400 frames, 1 and 2 workers
    python benchmarks/bench_rdsgen.py --n 2000 --json out/bench_rdsgen.json

Each run writes a real file (into a temporary folder, deleted afterwards) through the same
code path as the command, and reports wall time, frames/s, bytes per frame and the time
`rdsgen --n 2000` would take at that rate. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

from rdsgen import RDSParams, __version__
from rdsgen.generate import write_dataset


def measure(n: int, workers: int, repeats: int) -> dict:
    """Best of `repeats` runs of n default-size frames with `workers` processes."""
    params = RDSParams(n=n)
    best = None
    with tempfile.TemporaryDirectory() as folder:
        for r in range(repeats):
            summary = write_dataset(params, Path(folder) / f"bench{r}.h5", workers=workers)
            os.unlink(summary.path)
            if best is None or summary.seconds < best.seconds:
                best = summary
    fps = best.frames / best.seconds
    return {"workers": workers, "frames": best.frames, "seconds": round(best.seconds, 3),
            "frames_per_s": round(fps, 2), "bytes_per_frame": best.bytes // best.frames,
            "projected_s_for_2000": round(2000 / fps, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=400, help="frames per run")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=1, help="runs per setting (best kept)")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    p = RDSParams()
    print(f"rdsgen {__version__}, {p.height}x{p.width}, max_disp {p.max_disp:g}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"{'workers':>7} {'frames':>6} {'seconds':>8} {'frames/s':>9} {'KiB/frame':>9} "
          f"{'2000 frames':>11}")
    rows = []
    for workers in args.workers:
        row = measure(args.n, workers, args.repeats)
        rows.append(row)
        print(f"{workers:>7} {row['frames']:>6} {row['seconds']:>8.2f} "
              f"{row['frames_per_s']:>9.1f} {row['bytes_per_frame'] / 1024:>9.0f} "
              f"{row['projected_s_for_2000']:>10.1f}s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"version": __version__, "cpus": os.cpu_count(),
                                         "params": p.to_dict(), "runs": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
