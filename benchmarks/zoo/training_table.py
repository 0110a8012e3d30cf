"""The zoo's training at its one budget, from the shipped sidecars: one Markdown row per
``zoo-*`` checkpoint (and per extra seed run named on the command line).

    python benchmarks/zoo/training_table.py                       # dicc/weights/zoo-*.json
    python benchmarks/zoo/training_table.py runs/zoo-dispnetc-seed1

Per network: learnable parameters, steps, minutes of training steps and seconds a step (this
project's 2-core CPU, the sidecar's ``device``), and the validation of the run (data/mix.h5's
test split, the budget's 40 frames) at its last step and its best, from ``val_curve``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from dicc.hub.checkpoint import pretrained_path, read_sidecar
from dicc.hub.resolve import resolve_model
from dicc.hub.shipped import SHIPPED
from dicc.models.layers import count_parameters

HEADER = ("| network | parameters | steps | minutes | s/step | val EPE, last (px) | "
          "val bad-3, last (%) | val EPE, best (step) |\n|---|---:|---:|---:|---:|---:|---:|---:|")


def _row(name: str, sidecar: dict[str, Any], parameters: int) -> str:
    curve = sidecar.get("val_curve") or []
    last = curve[-1] if curve else {}
    best = min(curve, key=lambda point: point["epe"]) if curve else None
    minutes = float(sidecar.get("train_minutes") or 0.0)
    seconds = 60.0 * minutes / max(int(sidecar["step"]), 1)
    best_text = f"{best['epe']:.2f} ({best['step']})" if best else "–"
    epe = f"{last['epe']:.2f}" if last else "–"
    bad3 = f"{last['bad_3']:.1f}" if last else "–"
    return (f"| {name} | {parameters:,} | {sidecar['step']} | {minutes:.1f} | {seconds:.2f} | "
            f"{epe} | {bad3} | {best_text} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", help="more dicc train run folders (another seed)")
    args = parser.parse_args(argv)
    rows = []
    for name, shipped in SHIPPED.items():
        if shipped.budget == "zoo":
            rows.append(_row(name, read_sidecar(pretrained_path(name)),
                             count_parameters(resolve_model(name).model)))
    for run in args.runs:  # the run's last checkpoint, as the shipped ones are
        last = str(Path(run) / "last")
        rows.append(_row(Path(run).name, read_sidecar(last),
                         count_parameters(resolve_model(last).model)))
    sys.stdout.write("\n".join((HEADER, *rows)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
