"""A report scored on many machines: what a part (``dicc report --shard K/N``) writes, and how
``dicc report --merge`` takes the parts back (:mod:`dicc.evaluation.scoring.shards` checks
that they belong together).

A part scores its round-robin share of the report's cells (model x measure) and writes
``OUT/part.json``: its manifest, the report's whole config and each of its cells' scores
(failed ones too, so that a merge never calls a model again). The merge rebuilds the config
from the parts, checks that the models load as they did, and renders from the carried
scores: the same report.json scores as one machine.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from dicc.errors import UsageError
from dicc.evaluation.report.models import Entry
from dicc.evaluation.scoring.shards import (
    Shard,
    check_parts,
    manifest,
    read_part,
    scored_settings,
)
from dicc.files import jsonable, write_json

PART_FILE = "part.json"
# Settings that say where things go or how fast, not what is scored.
UNSCORED = ("out", "shard", "merge", "resume", "cache", "threads", "model_timeout", "device")
Cell = tuple[str, str]  # (model spec, measure key)


def settings(config: Any, entries: list[Entry]) -> dict[str, Any]:
    """What decides a part's numbers: the config but :data:`UNSCORED`, and which weights each
    model loaded (its checkpoint's id; its config for a model without one)."""
    kept = scored_settings(config, UNSCORED)
    # as a part's file holds them, so that the two compare
    kept["weights"] = jsonable({e.spec: None if e.loaded is None else
                                (e.loaded.checkpoint or {}).get("id") or e.loaded.config
                                for e in entries})
    return kept


def write_part(out: Path, shard: Shard, config: Any, entries: list[Entry],
               scores: list[dict[str, Any]]) -> Path:
    """``out/part.json``: part ``shard``'s manifest, ``config`` and its cells' ``scores``."""
    return write_json(out / PART_FILE, {
        "shard": manifest("report", shard, settings(config, entries)),
        "config": dataclasses.asdict(config), "scores": scores,
    })


def read_parts(paths: tuple[str, ...]) -> tuple[dict[str, Any], dict[str, Any],
                                                 dict[Cell, dict[str, Any]]]:
    """(config fields, settings, scores by cell) of the parts at ``paths`` (part folders or
    their part.json files), once they are known to be every part of one report."""
    files = [Path(p).expanduser() / PART_FILE if Path(p).expanduser().is_dir()
             else Path(p).expanduser() for p in paths]
    parts = check_parts("report", [(path, read_part(path)) for path in files])
    scores = {(score["model_spec"], score["domain_key"]): score
              for part in parts for score in part["scores"]}
    return parts[0]["config"], parts[0]["shard"]["settings"], scores


def check_same_models(expected: dict[str, Any], now: dict[str, Any]) -> None:
    """UsageError when the merge's models or settings are not the parts' (a checkpoint
    replaced since, say): their scores would not be this report's."""
    if expected != now:
        keys = sorted(k for k in {*expected, *now} if expected.get(k) != now.get(k))
        raise UsageError(f"--merge: the parts were scored with other {', '.join(keys)} than "
                         "this machine loads now (a checkpoint replaced since?): merge where "
                         "the parts' models are")
