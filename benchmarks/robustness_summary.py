"""The headline figures of ``dicc robustness`` sweeps, one row per model, as Markdown tables.

    dicc robustness --model A --model B ... --corruptions common --consistent \\
        --attacks fgsm,pgd,bim,apgd,cospgd,stereo --cue-frames 8 --out runs/sweep
    python benchmarks/robustness_summary.py runs/sweep/robustness.json [more.json ...]

Per model: the clean EPE and bad-3; per views (``both``, ``left``, ``right``,
``consistent``) the corrupted EPE averaged over every corruption and severity of the sweep,
and the mCE against the sweep's reference; each attack's EPE per views attacked (a table
each); the output stability averaged
over the corruptions on both views; the monocular-reliance index. Intervals are 95 %
bootstrap intervals over frames: an average over cells is taken frame by frame first (each
cell scores the same frames), then resampled over frames. A model in several files is taken
from the first; a figure no cell of a model gives is ``–`` with the reason under the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dicc.evaluation.scoring.statistics import Interval, mean_interval

VIEWS = ("both", "left", "right", "consistent")


def _text(interval: Interval | None, digits: int = 2) -> str:
    return "–" if interval is None else interval.text(digits)


def frame_average(cells: list[dict[str, Any]], metric: str) -> Interval | None:
    """`metric` (region ``all``) of each frame averaged over `cells`, then over frames with
    its bootstrap interval; None without cells."""
    rows = [[frame["metrics"]["all"][metric] if metric in frame["metrics"]["all"]
             else frame.get(metric) for frame in cell["per_image"]] for cell in cells]
    if not rows or len({len(row) for row in rows}) != 1:
        return None
    values = np.array(rows, dtype=np.float64)
    return mean_interval(np.nanmean(values, axis=0))


def model_rows(document: dict[str, Any], model: str) -> dict[str, str]:
    """The table cells of `model` in a sweep `document`."""
    cells = [c for c in document["cells"] if c["model"] == model and c["status"] == "ok"]
    clean = next((c for c in cells if c["kind"] == "clean"), None)
    row = {"model": model}
    if clean:
        row["clean EPE"] = _text(Interval.from_json(clean["intervals"]["all"]["epe"]))
        row["clean bad-3 %"] = _text(Interval.from_json(clean["intervals"]["all"]["bad_3"]), 1)
    for views in VIEWS:
        corrupted = [c for c in cells if c["kind"] == "corruption" and c["views"] == views]
        row[f"corrupted EPE, {views}"] = _text(frame_average(corrupted, "epe"))
        mce = next((e for e in document.get("mce", []) if e["model"] == model
                    and e["views"] == views and e["metric"] == "mce_epe"), None)
        row[f"mCE, {views}"] = _text(Interval.from_json(mce))
    for cell in cells:
        if cell["kind"] == "attack":
            name = f"{cell['attack']} {cell['eps_255']:g}/255, {cell['views']}"
            row[name] = _text(Interval.from_json(cell["intervals"]["all"]["epe"]))
    both = [c for c in cells if c["kind"] == "corruption" and c["views"] == "both"]
    row["stability px, both"] = _text(frame_average(both, "stability"))
    cue = next((c for c in cells if c["kind"] == "cue"), None)
    if cue:
        row["monocular reliance"] = _text(
            Interval.from_json(cue["intervals"]["all"]["monocular_reliance"]))
    return row


def not_run(document: dict[str, Any], model: str) -> list[str]:
    """One line per cell of `model` that did not finish: its kind, what and reason."""
    lines = []
    for c in document["cells"]:
        if c["model"] == model and c["status"] != "ok":
            what = c.get("attack") or c.get("corruption") or c["kind"]
            views = f" on {c['views']}" if c.get("views") else ""
            reason = f" ({c['reason']})" if c.get("reason") else ""
            lines.append(f"{model}, {c['kind']} {what}{views}: {c['status']}{reason}")
    return lines


def markdown(rows: list[dict[str, str]], columns: list[str]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|---|" + "---:|" * (len(columns) - 1)]
    lines += ["| " + " | ".join(row.get(column, "–") for column in columns) + " |"
              for row in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path, help="dicc robustness JSON files")
    args = parser.parse_args(argv)
    rows, notes, seen = [], [], set()
    for path in args.results:
        try:
            document = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            print(f"robustness_summary: cannot read {path} ({err})", file=sys.stderr)
            return 2
        for model in document["config"]["models"]:
            if model not in seen:
                seen.add(model)
                rows.append(model_rows(document, model))
                notes += not_run(document, model)
    columns = list(dict.fromkeys(key for row in rows for key in row))
    corruption = [c for c in columns if c.startswith(("model", "clean", "corrupted", "mCE"))]
    tables = [corruption]
    for views in VIEWS:  # the attacks' EPE, a table per views attacked
        tables.append(["model", *[c for c in columns if c.endswith(f"/255, {views}")]])
    tables.append(["model", *[c for c in columns if c not in corruption and "/255, " not in c]])
    print("\n\n".join(markdown(rows, table) for table in tables if len(table) > 1))
    if notes:
        print("\nCells without values:\n" + "\n".join(f"- {line}" for line in notes[:40]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
