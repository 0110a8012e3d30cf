"""Scoring on many machines: ``--shard K/N`` scores a deterministic part, ``--merge`` pools
the parts into the result of a one-machine run.

Parts are named as rdsgen names its shards (``K/N``, 1 <= K <= N). ``dicc eval`` splits its
frames into N contiguous parts (rdsgen's split); ``dicc report`` and ``dicc robustness`` deal
their cells (model x measure) round-robin, so that slow models spread over the parts. Every
part writes its own file atomically with a manifest: the command, K/N, the settings that
decide its numbers and a digest of the code. A merge refuses files that are not parts, parts
of other settings or code, and repeated or missing parts (naming which, so that a failed
part is rerun alone), and pools them to the same numbers, to the last bit, as one machine
that scored every frame in order (:meth:`dicc.evaluation.scoring.metrics.PooledMetrics.merged`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import typing
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import dicc
import dicc.datasets
import dicc.evaluation
import rdsgen
import rdsgen.io
from dicc import __version__
from dicc.errors import UsageError
from dicc.files import jsonable

FORMAT = "dicc-shard/1"
T = TypeVar("T")


@dataclass(frozen=True)
class Shard:
    """Part ``index`` (K, from 1) of ``count`` (N)."""

    index: int
    count: int

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"

    def frames(self, total: int) -> range:
        """This part's frames of ``total``: rdsgen's contiguous split."""
        return rdsgen.io.shard_range(total, (self.index, self.count))

    def cells(self, items: Sequence[T]) -> list[T]:
        """This part's items of ``items``, dealt round-robin: every N-th from the K-th."""
        return list(items[self.index - 1::self.count])


def parse_shard(text: str, flag: str = "--shard") -> Shard:
    """``K/N`` -> Shard; a one-line UsageError otherwise."""
    parts = rdsgen.io.split_shard(text)
    if parts is None:
        raise UsageError(f"{flag} {text!r} is not K/N with 1 <= K <= N; e.g. {flag} 1/4")
    return Shard(*parts)


@functools.cache
def code_digest() -> str:
    """A digest of the source files of rdsgen and dicc (dicc.evaluation and dicc.datasets
    included): parts scored by other code do not merge."""
    digest = hashlib.sha256()
    roots = {Path(p) for package in (rdsgen, dicc, dicc.datasets, dicc.evaluation)
             for p in package.__path__}
    for root in sorted(roots):
        for path in sorted(root.rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def manifest(command: str, shard: Shard, settings: dict[str, Any]) -> dict[str, Any]:
    """The record a part's file carries: what made it, which part, the ``settings`` (JSON)
    that decide its numbers."""
    return {"format": FORMAT, "command": command, "part": [shard.index, shard.count],
            "settings": settings, "code": code_digest(), "dicc_version": __version__}


def scored_settings(config: Any, run_only: Collection[str]) -> dict[str, Any]:
    """The fields of dataclass ``config`` but ``run_only`` (those that say where things go or
    how fast, not what is scored), as a part's JSON holds them: the settings that its
    manifest carries and that a merge or a resume compares."""
    return {key: value for key, value in jsonable(dataclasses.asdict(config)).items()
            if key not in run_only}


def read_part(path: str | Path) -> dict[str, Any]:
    """The JSON document of part file ``path``; UsageError when it is none."""
    path = Path(path).expanduser()
    try:
        document = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise UsageError(f"--merge {path}: no such file") from None
    except (OSError, ValueError, RecursionError) as err:
        raise UsageError(f"--merge {path}: not a part's JSON file ({err})") from None
    if not isinstance(document, dict) or not isinstance(document.get("shard"), dict) \
            or document["shard"].get("format") != FORMAT:
        raise UsageError(f"--merge {path} is not a part written with --shard K/N")
    return document


def check_parts(command: str, parts: Sequence[tuple[Path, dict[str, Any]]]) -> list[dict]:
    """The documents of ``parts`` ((path, document) pairs, as :func:`read_part` gives them) in
    part order, once each is known to be a part of one ``command`` run: the same N, settings
    and code, every part there once. UsageError naming what is wrong otherwise."""
    if not parts:
        raise UsageError("--merge needs the part files, e.g. --merge part1.json part2.json")
    first_path, first = parts[0]
    count = first["shard"]["part"][1]
    seen: dict[int, Path] = {}
    for path, document in parts:
        record = document["shard"]
        index, total = record["part"]
        if record["command"] != command:
            raise UsageError(f"--merge {path} is a part of dicc {record['command']}, not of "
                             f"dicc {command}")
        if total != count:
            raise UsageError(f"--merge {path} is part {index}/{total}, {first_path} one of "
                             f"{count}: merge the parts of one run")
        if index in seen:
            raise UsageError(f"--merge: part {index}/{count} given twice ({seen[index]} and "
                             f"{path}); give each part once")
        seen[index] = path
        if record["code"] != first["shard"]["code"]:
            raise UsageError(f"--merge {path} was scored by other code than {first_path} "
                             f"(dicc {record['dicc_version']}, code {record['code']} against "
                             f"{first['shard']['code']}): rerun the parts with one version")
        if record["settings"] != first["shard"]["settings"]:
            keys = sorted(k for k in {*record["settings"], *first["shard"]["settings"]}
                          if record["settings"].get(k) != first["shard"]["settings"].get(k))
            raise UsageError(f"--merge {path} was scored with other settings than "
                             f"{first_path} ({', '.join(keys)} differ): merge the parts of "
                             "one run")
    missing = [f"{k}/{count}" for k in range(1, count + 1) if k not in seen]
    if missing:
        raise UsageError(f"--merge: part {', '.join(missing)} missing; score it with --shard "
                         f"{missing[0]} and merge again")
    return [document for _, document in sorted(parts, key=lambda p: p[1]["shard"]["part"][0])]


def config_from_json(cls: type[T], fields: dict[str, Any], **changes: Any) -> T:
    """The config (frozen dataclass ``cls``) that a part's JSON ``fields`` record, JSON lists
    back into the tuples it holds, with ``changes`` on top (where the merge writes)."""
    hints = typing.get_type_hints(cls)
    values = {name: tuple(value) if isinstance(value, list)
              and typing.get_origin(hints[name]) is tuple else value
              for name, value in fields.items()}
    return dataclasses.replace(cls(**values), **changes)
