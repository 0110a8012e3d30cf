"""The zoo's training at its one budget: one Markdown row per shipped ``zoo-*`` checkpoint,
per other seed's record in ``benchmarks/zoo/seeds/`` and per run named on the command line,
then the seed spread of every network trained with more than one seed.

    python benchmarks/zoo/training_table.py                       # shipped zoo-* and seeds/
    python benchmarks/zoo/training_table.py runs/zoo-dispnetc-seed2

Per network: learnable parameters, steps, minutes of training steps and seconds a step (this
project's 2-core CPU, whose torch kernels the sidecar's ``device`` names), and the validation
of the run (data/mix.h5's test split, the budget's 40 frames) at its last step and its best,
from ``val_curve``.

A seed's record is its run's ``last.json`` (no weights: the verdict uses seed 0, the shipped
one), copied when its steps are done:
``cp runs/zoo-dispnetc-seed1/last.json benchmarks/zoo/seeds/zoo-dispnetc-seed1.json``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

from dicc.hub.checkpoint import pretrained_path, read_sidecar
from dicc.hub.shipped import SHIPPED
from dicc.models.layers import count_parameters
from dicc.models.registry import build_model

SEEDS = Path(__file__).resolve().parent / "seeds"
HEADER = ("| network | parameters | steps | minutes | s/step | CPU kernels | val EPE, last (px) | "
          "val bad-3, last (%) | val EPE, best (step) |\n"
          "|---|---:|---:|---:|---:|---|---:|---:|---:|")
SPREAD_HEADER = ("| architecture | seeds | val EPE, last (px) | spread (px) | val bad-3, last (%) "
                 "| spread (pp) |\n|---|---|---|---:|---|---:|")


def _last(sidecar: dict[str, Any]) -> dict[str, Any]:
    curve = sidecar.get("val_curve") or []
    return curve[-1] if curve else {}


def _kernels(sidecar: dict[str, Any]) -> str:
    """The torch CPU kernels of the machine that made the sidecar (AVX2, AVX512: its device
    line): minutes compare only between rows of one kind, the project's CPUs change."""
    found = re.search(r"torch kernels (\w+)", sidecar.get("device") or "")
    return found.group(1) if found else "–"


def _row(name: str, sidecar: dict[str, Any]) -> str:
    curve = sidecar.get("val_curve") or []
    last = _last(sidecar)
    best = min(curve, key=lambda point: point["epe"]) if curve else None
    minutes = float(sidecar.get("train_minutes") or 0.0)
    seconds = 60.0 * minutes / max(int(sidecar["step"]), 1)
    best_text = f"{best['epe']:.2f} ({best['step']})" if best else "–"
    epe = f"{last['epe']:.2f}" if last else "–"
    bad3 = f"{last['bad_3']:.1f}" if last else "–"
    parameters = count_parameters(build_model(sidecar["model"], **sidecar["options"]))
    return (f"| {name} | {parameters:,} | {sidecar['step']} | {minutes:.1f} | {seconds:.2f} | "
            f"{_kernels(sidecar)} | {epe} | {bad3} | {best_text} |")


def spread(runs: dict[str, dict[str, Any]]) -> list[str]:
    """Rows of the seed spread: per architecture with finished runs of two or more seeds,
    each seed's last validation EPE (px) and bad-3 (%) and their range (max - min)."""
    finished: dict[str, dict[int, dict[str, Any]]] = {}
    for sidecar in runs.values():  # a seed named twice (a run and its record) counts once
        last = _last(sidecar)
        if last and sidecar["step"] == sidecar.get("total_steps", sidecar["step"]):
            finished.setdefault(sidecar["model"], {}).setdefault(sidecar["config"]["seed"], last)
    rows = []
    for model, by_seed in sorted(finished.items()):
        if len(by_seed) < 2:
            continue
        seeds = sorted(by_seed.items())
        epe = [last["epe"] for _, last in seeds]
        bad3 = [last["bad_3"] for _, last in seeds]
        rows.append(f"| {model} | {', '.join(str(seed) for seed, _ in seeds)} | "
                    f"{', '.join(f'{v:.2f}' for v in epe)} | {max(epe) - min(epe):.2f} | "
                    f"{', '.join(f'{v:.1f}' for v in bad3)} | {max(bad3) - min(bad3):.1f} |")
    return rows


def _record(path: Path) -> dict[str, Any]:
    """A run folder's last sidecar, or a seed record (a sidecar's JSON)."""
    return json.loads(path.read_text()) if path.suffix == ".json" else read_sidecar(
        str(path / "last"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", type=Path,
                        help="more dicc train run folders or seed records (.json)")
    args = parser.parse_args(argv)
    for path in args.runs:
        if not (path / "last.json").is_file() and not (path.suffix == ".json" and path.is_file()):
            parser.error(f"{path}: neither a dicc train run folder (no last.json) nor a seed "
                         "record (.json); give a run's folder or its copied last.json")
    runs = {name: read_sidecar(pretrained_path(name))
            for name, shipped in SHIPPED.items() if shipped.budget == "zoo"}
    for path in [*sorted(SEEDS.glob("*.json")), *args.runs]:
        runs[path.stem if path.parent == SEEDS else str(path)] = _record(path)
    lines = [HEADER, *(_row(name, sidecar) for name, sidecar in runs.items())]
    rows = spread(runs)
    if rows:
        lines += ["", SPREAD_HEADER, *rows]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
