"""The robustness sweep behind ``dicc robustness``: every model on one dataset, clean, under
each corruption x severity x views (:mod:`dicc.evaluation.robustness.corruptions`; views
``consistent`` too) and each attack x eps x views (:mod:`dicc.evaluation.robustness.attacks`),
through the one evaluation loop, with the measures of :mod:`dicc.evaluation.robustness.results`
(regions all/noc/occ, output stability, intervals over frames, CE and mCE against the
``reference`` model, which also runs the clean and corruption cells where it is no ``--model``),
and with ``cue_frames`` each model's monocular reliance (:mod:`dicc.evaluation.robustness.cue`).

Writes ``OUT/robustness.json`` (format ``dicc-robustness/2``: per cell its intervals and
per-frame values) and ``OUT/robustness.csv`` (the long table of
:func:`dicc.evaluation.robustness.results.long_rows`), both rewritten atomically after each
model and, between, after a cell every :data:`WRITE_EVERY` s or so; ``resume`` keeps the
finished cells of an earlier run with the same settings. A model that is not attackable by
gradient (SGBM, ONNX Runtime, a network that hides its gradient) gets its attack cells with
status ``not attackable by gradient`` and no metrics.

A model never costs the others their cells: where its code raises (a ``ModelError``: its
factory, its forward) or it cannot take the frames (a ``UsageError``: too small, an output
that is no disparity), that cell gets status ``failed`` and the one-line ``reason``, and its
next cells are tried; where it stopped the run (``ModelStopped``: ``sys.exit``, past
``--model-timeout``), its remaining cells are marked failed without calling it again. The
result's ``failures`` hold each failed model's first error, which ``dicc robustness`` prints
after writing everything (exit 1, or 2 when every failure is a usage error).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from dicc.datasets import DatasetError
from dicc.datasets.base import StereoDataset
from dicc.datasets.registry import data_paths
from dicc.devices import pick_device
from dicc.errors import ModelError, ModelStopped, UsageError, checked_timeout, model_timeout
from dicc.evaluation.robustness import cue, results
from dicc.evaluation.robustness.attacks import (
    ATTACKS,
    NotAttackable,
    attack_perturbation,
    is_attackable,
    parse_attack,
)
from dicc.evaluation.robustness.corruptions import (
    COMMON,
    CORRUPTION_VIEWS,
    CORRUPTIONS,
    FAMILIES,
    SEVERITIES,
    VIEWS,
    CorruptedDataset,
    check_corruption,
    check_severity,
    check_views,
    corrupt_view,
    require_library,
)
from dicc.evaluation.scoring.metrics import NONFINITE, nonfinite_warning
from dicc.evaluation.scoring.runner import check_output, environment, evaluate, open_dataset
from dicc.evaluation.scoring.shards import Shard, manifest, parse_shard, scored_settings
from dicc.evaluation.scoring.statistics import NO_VALUE, Interval
from dicc.files import atomic_write, jsonable, refuse_onto_inputs, write_json
from dicc.hub.checkpoint import model_files
from dicc.hub.resolve import LoadedModel, resolve_model

FORMAT = "dicc-robustness/2"
NOT_ATTACKABLE = "not attackable by gradient"
FAILED = "failed"
FINISHED = ("ok", NOT_ATTACKABLE, cue.NOT_TESTED)  # what resume keeps: a failed cell is tried again
# Settings that change how a sweep runs, not what it measures: resume may differ in them.
RUN_ONLY = ("out", "device", "threads", "model_timeout", "resume")
WRITE_EVERY = 10.0  # seconds: the least time between two writes of the files after a cell


@dataclass(frozen=True)
class RobustnessConfig:
    """One sweep. ``models``: ``--model`` specs; ``frames``: the first N frames (None: all);
    ``eps``: attack budgets in 1/255 image units; an empty ``corruptions`` / ``attacks``
    leaves that part out; ``threads``: torch CPU threads (None: torch's default);
    ``reference``: the model spec of CE and mCE (``none``: no mCE); ``resume``: keep the
    finished cells of the results in ``out``."""

    models: tuple[str, ...]
    data: str
    split: str = "test"
    frames: int | None = None
    corruptions: tuple[str, ...] = COMMON
    severities: tuple[int, ...] = SEVERITIES
    views: tuple[str, ...] = VIEWS
    attacks: tuple[str, ...] = ATTACKS
    eps: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)
    steps: int = 10
    seed: int = 0
    out: str = "robustness"
    device: str = "auto"
    threads: int | None = None
    allow_untrained: bool = False
    model_timeout: float | None = None  # seconds a model call may take (None: no bound)
    reference: str = "sgbm"
    cue_frames: int | None = None  # cue-conflict frames of the reliance cell (None: no cell)
    resume: bool = False
    shard: str | None = None  # K/N: run part K of N of the cells (dicc.evaluation.scoring.shards)

    def validate(self) -> RobustnessConfig:
        if not self.models:
            raise UsageError("name at least one --model")
        for name in self.corruptions:
            check_corruption(name, SEVERITIES[0])
        for severity in self.severities:
            check_severity(severity)
        for views in self.views:
            check_views(views, CORRUPTION_VIEWS)
        for eps in self.eps:
            if not 0 < eps <= 255:
                raise UsageError(f"--eps takes budgets in 1/255 units in (0, 255], got {eps:g}")
        for spec in self.attacks:  # parse_attack checks the name, options, steps and seed
            parse_attack(spec, eps=1 / 255, steps=self.steps, step_size=None, seed=self.seed)
        for value, flag in ((self.frames, "--frames"), (self.threads, "--threads"),
                            (self.cue_frames, "--cue-frames")):
            if value is not None and value < 1:
                raise UsageError(f"{flag} must be a positive integer, got {value}")
        checked_timeout(self.model_timeout)
        if self.shard is not None:
            parse_shard(self.shard)
        if self.corruptions:
            require_library()
        return self


# ---------------------------------------------------------------------------- the options


def parse_list(text: str, flag: str) -> tuple[str, ...]:
    """``a,b,c`` -> ("a", "b", "c"); empty items are a UsageError."""
    items = tuple(item.strip() for item in text.split(","))
    if not all(items):
        raise UsageError(f"{flag} {text!r} has an empty item: write NAME,NAME,...")
    return items


def parse_corruptions(text: str) -> tuple[str, ...]:
    """``all`` (19), ``common`` (the 15 of the benchmark), ``none``, or ``name,name,...``."""
    named = {"all": CORRUPTIONS, "common": COMMON, "none": ()}
    if text in named:
        return named[text]
    names = parse_list(text, "--corruptions")
    unknown = [name for name in names if name not in CORRUPTIONS]
    if unknown:
        raise UsageError(f"--corruptions: unknown {', '.join(unknown)}; choose all, common, "
                         f"none or names from {', '.join(CORRUPTIONS)}")
    return names


def parse_severities(text: str) -> tuple[int, ...]:
    """``1-5`` (a range) or ``1,3,5``: severities in 1-5."""
    parts = text.split("-") if "-" in text else parse_list(text, "--severities")
    try:
        numbers = [int(part) for part in parts]
    except ValueError:
        raise UsageError(f"--severities {text!r}: write a range such as 1-5 or a list such "
                         "as 1,3,5") from None
    if "-" in text:
        if len(numbers) != 2:
            raise UsageError(f"--severities {text!r}: write a range as LOW-HIGH, e.g. 1-5")
        numbers = list(range(numbers[0], numbers[1] + 1))
    values = tuple(numbers)
    if not values or any(value not in SEVERITIES for value in values):
        raise UsageError(f"--severities {text!r}: severities are 1 to 5")
    return values


def parse_views(text: str) -> tuple[str, ...]:
    """``both,left,right``, ``consistent`` or any of them."""
    views = parse_list(text, "--views")
    for view in views:
        check_views(view, CORRUPTION_VIEWS)
    return views


def parse_attacks(text: str) -> tuple[str, ...]:
    """``none`` or attack specs ``name[?k=v&...],...`` (:func:`.attacks.parse_attack`), e.g.
    ``fgsm,pgd,bim,apgd,cospgd,stereo`` or ``pgd?norm=l2&eps=0.5,apgd?target=4``."""
    if text == "none":
        return ()
    specs = parse_list(text, "--attacks")
    for spec in specs:
        try:
            parse_attack(spec, eps=1 / 255)
        except UsageError as err:
            raise UsageError(f"--attacks: {err} (or none)") from None
    return specs


def parse_eps(text: str) -> tuple[float, ...]:
    """``1,2,4,8``: budgets in 1/255 units."""
    items = parse_list(text, "--eps")
    try:
        return tuple(float(item) for item in items)
    except ValueError:
        raise UsageError(f"--eps {text!r}: write budgets in 1/255 units, e.g. 1,2,4,8") from None


# ---------------------------------------------------------------------------- the sweep


@dataclass(frozen=True)
class Cell:
    """One condition of the sweep: clean, a corruption or an attack (eps in 1/255 units)."""

    kind: str  # clean | corruption | attack | cue (the cue-conflict frames' reliance)
    corruption: str | None = None
    severity: int | None = None
    attack: str | None = None
    eps: float | None = None
    views: str | None = None

    def describe(self, steps: int) -> dict[str, Any]:
        """The cell's fields for the JSON and the CSV; an attack's eps (in 1/255 units) and
        steps are those it runs with: its spec's own where it names them."""
        attack = (parse_attack(self.attack, eps=self.eps / 255, steps=steps, step_size=None)
                  if self.attack else None)
        return {
            "kind": self.kind,
            "family": FAMILIES[self.corruption] if self.corruption else None,
            "corruption": self.corruption, "severity": self.severity,
            "attack": self.attack, "eps_255": round(attack.eps * 255, 6) if attack else None,
            "steps": attack.iterations if attack else None,
            "views": self.views,
        }


def cells(config: RobustnessConfig, attacks: bool = True) -> list[Cell]:
    """The sweep's cells in order: clean, corruptions, then (with `attacks`) the attacks,
    on the views of :data:`VIEWS` that each takes (``consistent`` is a corruption's; the
    ``stereo`` attack takes ``both`` only), each once (:func:`cell_key`)."""
    out = [Cell("clean")]
    out += [Cell("corruption", corruption=name, severity=severity, views=views)
            for name in config.corruptions for severity in config.severities
            for views in config.views]
    if attacks:
        out += [Cell("attack", attack=method, eps=eps, views=views)
                for method in config.attacks for eps in config.eps for views in config.views
                if views in VIEWS and _takes_views(method, views)]
    # A spec that names its own eps runs alike at every --eps: one cell.
    unique: dict[str, Cell] = {}
    for cell in out:
        unique.setdefault(cell_key(cell.describe(config.steps)), cell)
    return list(unique.values())


def _takes_views(spec: str, views: str) -> bool:
    """Whether attack `spec` (already checked) can perturb `views`."""
    try:
        parse_attack(spec, eps=1 / 255, views=views)
    except UsageError:
        return False
    return True


def plan(config: RobustnessConfig) -> list[tuple[str, list[Cell]]]:
    """(model spec, its cells) in the order they run: each ``--model``, then the reference
    model (clean and corruption cells) where it is none of them and the sweep has corruptions
    to compare it on."""
    todo = [(spec, cells(config) + cue_cells(config)) for spec in config.models]
    if (config.reference != "none" and config.corruptions
            and config.reference not in config.models):
        todo.append((config.reference, cells(config, attacks=False)))
    return todo


def cue_cells(config: RobustnessConfig) -> list[Cell]:
    """The monocular-reliance cell on ``cue_frames`` cue-conflict frames (none without)."""
    return [Cell("cue")] if config.cue_frames else []


def plan_text(todo: list[tuple[str, list[Cell]]], reference: str, frames: int,
              kept: int = 0) -> str:
    """The planned cells as one line: count per model (the reference marked) and in all,
    of `frames` frames each, and how many an earlier run already has (`kept`)."""
    per_model = ", ".join(f"{spec} {len(todo_cells)}" + (" (reference)" if spec == reference
                                                          else "")
                          for spec, todo_cells in todo)
    total = sum(len(todo_cells) for _, todo_cells in todo)
    done = f"; {kept} kept from the earlier run, {total - kept} to run" if kept else ""
    return f"planned cells: {per_model}; {total} in all, {frames} frames each{done}"


def part_of(todo: list[tuple[str, list[Cell]]], shard: Shard,
            steps: int) -> list[tuple[str, list[Cell]]]:
    """The models and cells of :func:`plan`'s ``todo`` that part ``shard`` runs: its
    round-robin share of every (model, cell), models without one left out (a model's clean
    cell runs with any other of its cells, as the stability's reference)."""
    mine = {(spec, cell_key(cell.describe(steps)))
            for spec, cell in shard.cells([(spec, cell) for spec, cs in todo for cell in cs])}
    kept = [(spec, [c for c in cs if (spec, cell_key(c.describe(steps))) in mine])
            for spec, cs in todo]
    return [(spec, cs) for spec, cs in kept if cs]


def cell_key(fields: dict[str, Any]) -> str:
    """What identifies a cell across runs: its :meth:`Cell.describe` fields, as text."""
    return json.dumps({key: fields.get(key) for key in _CELL_FIELDS}, sort_keys=True)


_CELL_FIELDS = tuple(Cell("clean").describe(1))


def cell_seconds(fields: dict[str, Any], call: float, corrupt: dict[str, float],
                 attackable: bool) -> float:
    """Seconds per frame of a cell, for the time estimate, from `call` (one model call) and
    `corrupt` (corruption name -> seconds for one view): a call, plus the corruption of each
    view it corrupts; for an attack three calls per step more (forward and backward), none
    where the model is not attackable."""
    if fields["kind"] == "corruption":
        views = 1 if fields["views"] in ("left", "right") else 2
        return call + views * corrupt.get(fields["corruption"], 0.0)
    if fields["kind"] == "attack":
        return call * (1 + 3 * fields["steps"]) if attackable else 0.0
    return call


def corruption_seconds(dataset: StereoDataset, config: RobustnessConfig) -> dict[str, float]:
    """Corruption name -> seconds to corrupt the first frame's left view (the faster of two
    tries, so that a first call's compilation is left out), for the time estimate."""
    if not len(dataset) or not config.corruptions:
        return {}
    view = dataset[0]["left"]
    severity = config.severities[len(config.severities) // 2]
    out = {}
    for name in config.corruptions:
        tries = []
        for _ in range(2):
            start = time.perf_counter()
            corrupt_view(view, name, severity, config.seed)
            tries.append(time.perf_counter() - start)
        out[name] = min(tries)
    return out


def settings(config: RobustnessConfig) -> dict[str, Any]:
    """The settings that decide what a sweep measures, as its JSON holds them."""
    return scored_settings(config, RUN_ONLY)


def resumed(config: RobustnessConfig, json_path: Path) -> dict[tuple[str, str], dict[str, Any]]:
    """The finished cells of the earlier run in `json_path` by (model, :func:`cell_key`); {}
    without ``resume`` or without the file. An unreadable file, another format or other
    settings are a one-line UsageError."""
    if not config.resume or not json_path.exists():
        return {}
    try:
        document = json.loads(json_path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"--resume: cannot read {json_path} ({err}); run without --resume "
                         "or choose another --out") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else None
        raise UsageError(f"--resume: {json_path} is format {found!r}, not {FORMAT}; run "
                         "without --resume or choose another --out")
    theirs = document.get("config", {})
    differ = [f"{key} {theirs.get(key)!r}, not {value!r}"
              for key, value in settings(config).items() if theirs.get(key) != value]
    if differ:
        raise UsageError(f"--resume: {json_path.parent} holds a sweep with other settings "
                         f"({'; '.join(differ[:3])}); resume with its settings or choose "
                         "another --out")
    return {(cell["model"], cell_key(cell)): cell for cell in document.get("cells", [])
            if cell.get("status") in FINISHED}


@dataclass
class RobustnessResult:
    """Everything the sweep wrote: the JSON document and the two paths; ``failures``: the
    first error of each model with failed cells, in the order of the models."""

    document: dict[str, Any]
    json_path: Path
    csv_path: Path
    failures: list[ModelError | UsageError] = field(default_factory=list)


def run_robustness(config: RobustnessConfig, progress: bool = False,
                   say: Callable[[str], Any] | None = None) -> RobustnessResult:
    """Resolve the data and every model of `config`, run every cell (the finished cells of
    an earlier run kept with ``resume``), write JSON and CSV after each; every model call
    bounded by ``model_timeout``. `say` gets the planned cells before the first and, at
    each model's first frame, its time estimate; `progress` shows a progress bar."""
    config.validate()
    with model_timeout(config.model_timeout):
        return _run_robustness(config, progress, say or (lambda _line: None))


def _run_robustness(config: RobustnessConfig, progress: bool,
                    say: Callable[[str], Any]) -> RobustnessResult:
    folder = check_output(config.out, "--out", folder=True)
    json_path = check_output(folder / "robustness.json", "--out")
    csv_path = check_output(folder / "robustness.csv", "--out")
    shard = None if config.shard is None else parse_shard(config.shard)
    todo = plan(config) if shard is None else part_of(plan(config), shard, config.steps)
    refuse_onto_inputs([*(("--model", path) for spec, _ in todo for path in model_files(spec)),
                        *(("--data", path) for path in data_paths(config.data))],
                       folders=[("--out", folder)])
    kept = resumed(config, json_path)
    device = pick_device(config.device)
    dataset = open_dataset(config.data, config.split)
    models = [_load(spec, device, config) for spec, _ in todo]
    frames = min(config.frames or len(dataset), len(dataset))
    say(plan_text(todo, config.reference, frames, len(kept)))
    corrupt = corruption_seconds(dataset, config) if len(kept) < sum(
        len(todo_cells) for _, todo_cells in todo) else {}
    threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        document: dict[str, Any] = {
            "format": FORMAT, **environment(device), "config": jsonable(asdict(config)),
            "dataset": {"spec": config.data, "name": dataset.name, "split": dataset.split,
                        "max_disp": dataset.max_disp, "frames": len(dataset)},
            "models": [], "cells": [], "mce": [],
        }
        if shard is not None:  # a part: merged with the others by dicc robustness --merge
            document["shard"] = manifest("robustness", shard, {
                k: v for k, v in settings(config).items() if k != "shard"})
        done: dict[tuple[str, str], dict[str, Any]] = dict(kept)
        order = [(spec, cell_key(cell.describe(config.steps))) for spec, todo_cells in todo
                 for cell in todo_cells]
        bar = tqdm(total=len(order) - len(kept), desc="robustness", unit="cell",
                   disable=None if progress else True)

        writes = ResultFiles(document, json_path, csv_path)

        def store(spec: str, cell: Cell, row: dict[str, Any]) -> None:
            done[(spec, cell_key(cell.describe(config.steps)))] = row
            document["cells"] = [done[key] for key in order if key in done]
            writes.now_and_then()
            bar.update()

        def note(line: str) -> None:
            with tqdm.external_write_mode():
                say(line)

        failures = []
        for (spec, todo_cells), (_, loaded) in zip(todo, models, strict=True):
            failure = _sweep_model(spec, loaded, dataset, todo_cells, config, done, store, note,
                                   corrupt)
            mine = [done[key] for key in order if key[0] == spec and key in done]
            document["models"].append({**_describe_model(spec, loaded, mine),
                                       "reference": spec == config.reference})
            failures += [failure] if failure is not None else []
            document["cells"] = [done[key] for key in order if key in done]
            document["mce"] = [] if shard else sweep_corruption_errors(document, config)
            writes.now()
        bar.close()
    finally:
        torch.set_num_threads(threads)
    return RobustnessResult(document, json_path, csv_path, failures)


def _estimate(spec: str, call: float, cells: list[Cell], config: RobustnessConfig,
              frames: int, corrupt: dict[str, float], attackable: bool) -> str:
    """The time-estimate line of a model from its first frame (`call` seconds) for its
    `cells` to run, `frames` frames each."""
    # The reliance cell runs its own cue_frames frames, a call each.
    total = sum((config.cue_frames or 0) * call if cell.kind == "cue" else frames * cell_seconds(
        cell.describe(config.steps), call, corrupt, attackable) for cell in cells)
    told = f"{total / 60:.1f} min" if total >= 120 else f"{total:.0f} s"
    return (f"estimate: {spec} ~{told} for its {len(cells)} cells to run ({call:.2f} s for "
            "its first frame; corruptions and attack steps counted as measured on frame 0)")


def sweep_corruption_errors(document: dict[str, Any], config: RobustnessConfig) -> list[dict]:
    """CE and mCE of every ``--model`` but the reference against it (none without one)."""
    if config.reference == "none" or not config.corruptions:
        return []
    return [entry for spec in config.models if spec != config.reference
            for entry in results.corruption_errors(document["cells"], spec, config.reference)]


def _load(spec: str, device: torch.device,
          config: RobustnessConfig) -> tuple[str, LoadedModel | ModelError]:
    """(spec, the model, its range open where it has none of its own: ``evaluate`` binds the
    data's) or (spec, the ModelError its code raised while loading: its cells fail); a spec
    that names no model is a UsageError here, before any cell."""
    try:
        return spec, resolve_model(spec, None, device, config.allow_untrained)
    except ModelError as err:
        return spec, err


def _sweep_model(spec: str, loaded: LoadedModel | ModelError, dataset: StereoDataset,
                 todo: list[Cell], config: RobustnessConfig,
                 done: dict[tuple[str, str], dict[str, Any]],
                 store: Callable[[str, Cell, dict[str, Any]], Any],
                 say: Callable[[str], Any], corrupt: dict[str, float],
                 ) -> ModelError | UsageError | None:
    """Every cell of `todo` that `done` lacks, each passed to `store` as it ends (failed
    cells with their reason, see the module docstring), the clean cell first and again
    where any other runs (its predictions are the stability's reference); `say` gets the
    time estimate at the first frame (`corrupt`: :func:`corruption_seconds`). Returns the
    first failure (None: none failed)."""
    missing = [cell for cell in todo if (spec, cell_key(cell.describe(config.steps))) not in done]
    if not missing:
        return None
    if missing[0] != Cell("clean"):
        missing.insert(0, Cell("clean"))
    attackable = not isinstance(loaded, ModelError) and is_attackable(loaded)
    frames = min(config.frames or len(dataset), len(dataset))
    clock = _first_frame(lambda seconds: say(_estimate(spec, seconds, missing, config, frames,
                                                       corrupt, attackable)))
    # A model that did not load, or stopped the run, is not called again.
    first = stopped = loaded if isinstance(loaded, ModelError) else None
    clean: list[np.ndarray] = []
    for cell in missing:
        error = stopped
        if error is None:
            try:
                row, predictions = _run_cell(loaded, dataset, cell, config,
                                             None if cell.kind == "clean" else clean, clock)
                clean = predictions if cell.kind == "clean" else clean
                store(spec, cell, row)
            except DatasetError:
                raise  # the data's, not the model's: the user's to fix, as in dicc eval
            except (ModelError, UsageError) as err:
                error, first = err, first or err
                stopped = err if isinstance(err, ModelStopped) else None
        if error is not None:
            store(spec, cell, {"model": spec, **cell.describe(config.steps), "status": FAILED,
                               "frames": 0, "reason": str(error)})
    return first


def _first_frame(callback: Callable[[float], Any]) -> Callable[..., None]:
    """An ``evaluate`` sink that calls `callback` once, with the seconds from its making to
    the first frame it sees (loading, perturbing and the model call of that frame)."""
    start = time.perf_counter()
    fired = False

    def sink(*_frame: Any) -> None:
        nonlocal fired
        if not fired:
            fired = True
            callback(time.perf_counter() - start)

    return sink


def _describe_model(spec: str, loaded: LoadedModel | ModelError,
                    done: list[dict[str, Any]]) -> dict[str, Any]:
    """The model's entry of the JSON; `done`: its cells (an attack may have found it not
    attackable at run time: a network that hides its gradient). ``failed``: how many of its
    cells failed; a model that failed to load has no name, source, range nor
    ``attackable`` (None)."""
    failed = sum(cell["status"] == FAILED for cell in done)
    if isinstance(loaded, ModelError):
        return {"spec": spec, "name": None, "source": None, "max_disp": None,
                "attackable": None, "failed": failed}
    refused = any(cell["status"] == NOT_ATTACKABLE for cell in done)
    return {"spec": loaded.spec, "name": loaded.name, "source": loaded.source,
            "max_disp": loaded.max_disp, "attackable": is_attackable(loaded) and not refused,
            "failed": failed}


def _run_cell(loaded: LoadedModel, dataset: StereoDataset, cell: Cell,
              config: RobustnessConfig, clean: list[np.ndarray] | None,
              clock: Callable[..., None]) -> tuple[dict[str, Any], list[np.ndarray]]:
    """One model on one cell: its row (intervals, aggregates and per-frame values,
    JSON-ready) and, for the clean cell (`clean` None), its predictions; other cells score
    their stability against `clean` (none where it is empty). `clock`: a sink told of each
    frame (:func:`_first_frame`)."""
    row: dict[str, Any] = {"model": loaded.spec, **cell.describe(config.steps)}
    if cell.kind == "cue":
        return {**row, **cue.reliance_cell(loaded, _cue_frames(dataset, config), clock)}, []
    data: StereoDataset = dataset
    perturb: Callable | None = None
    if cell.kind == "corruption":
        data = CorruptedDataset(dataset, cell.corruption, cell.severity, cell.views, config.seed)
    elif cell.kind == "attack":
        if not is_attackable(loaded):
            return {**row, "status": NOT_ATTACKABLE, "frames": 0}, []
        # The spec's own options win; --eps (L-inf, 1/255), --steps and Madry's step fill in.
        attack = parse_attack(cell.attack, eps=cell.eps / 255, steps=config.steps,
                              step_size=None, views=cell.views, seed=config.seed)
        perturb = attack_perturbation(attack)
    measures = results.FrameMeasures(dataset.max_disp, clean)
    try:
        result = evaluate(loaded, data, config.frames or 0, warmup=0, perturb=perturb,
                          sinks=(measures, clock))
    except NotAttackable as err:  # a torch network that hides its gradient
        return {**row, "status": NOT_ATTACKABLE, "frames": 0, "reason": str(err)}, []
    per_image = results.merge_frames(result.per_image, measures.rows)
    return {**row, "status": "ok", "frames": len(result.per_image),
            # Scored pixels the model predicted NaN or inf (counted as wrong in the metrics).
            NONFINITE: result.pooled.get("all", {}).get(NONFINITE, 0),
            "intervals": results.intervals(per_image),
            "aggregate": {"per_image_mean": result.per_image_mean, "pooled": result.pooled},
            "per_image": per_image}, measures.predictions


def _cue_frames(dataset: StereoDataset, config: RobustnessConfig) -> StereoDataset:
    """The sweep's cue-conflict frames at `dataset`'s size and range, rendered once into
    ``OUT/cue-frames.h5`` (kept there beside the results, reused while the settings hold)."""
    params = cue.cue_params(dataset, config.cue_frames or 0, config.seed)
    return cue.open_cue_frames(cue.cue_file(params, Path(config.out).expanduser()))


class ResultFiles:
    """The sweep's two files, rewritten atomically: :meth:`now`, or :meth:`now_and_then`
    after a cell, which writes only where :data:`WRITE_EVERY` seconds and ten times the last
    write's time have passed since it (the files grow with every cell: rewriting them after
    each would cost more than the cells of a fast model)."""

    def __init__(self, document: dict[str, Any], json_path: Path, csv_path: Path) -> None:
        self.document, self.json_path, self.csv_path = document, json_path, csv_path
        self.last, self.took = -math.inf, 0.0

    def now_and_then(self) -> None:
        if time.perf_counter() - self.last >= max(WRITE_EVERY, 10 * self.took):
            self.now()

    def now(self) -> None:
        start = time.perf_counter()
        text = results.csv_text(self.document)
        write_json(self.json_path, self.document)
        atomic_write(self.csv_path, lambda handle: handle.write(text.encode()))
        self.last = time.perf_counter()
        self.took = self.last - start


def summary(document: dict[str, Any]) -> str:
    """Per model: clean EPE, mean EPE and mean output stability per corruption family and
    per attack and eps (over views), mCE of the EPE per views against the reference, as
    lines for the terminal."""
    lines = []
    for model in document["models"]:
        spec = model["spec"]
        mine = [c for c in document["cells"] if c["model"] == spec and c["status"] == "ok"]
        parts = []
        for metric, label in (("epe", "EPE"), (results.STABILITY, "stability (px)")):
            groups: dict[str, list[float]] = {}
            for cell in mine:
                value = cell.get("intervals", {}).get("all", {}).get(metric, {}).get("estimate")
                if value is not None and math.isfinite(value):
                    groups.setdefault(_group(cell), []).append(value)
            if groups:
                parts.append(f"{label} " + ", ".join(f"{key} {sum(values) / len(values):.3f}"
                                                     for key, values in groups.items()))
        parts += _reliance_text(mine)
        mce = [entry for entry in document.get("mce", [])
               if entry["model"] == spec and entry["metric"] == "mce_epe"]
        if mce:
            parts.append(f"mCE (EPE) vs {document['config']['reference']}"
                         + (f" {mce[0]['reason']}" if mce[0].get("reason") else "") + ": "
                         + ", ".join(f"{entry['views']} "
                                     f"{(Interval.from_json(entry) or NO_VALUE).text(2)}"
                                     for entry in mce))
        if model["attackable"] is False and any(
                c["model"] == spec and c["kind"] == "attack" for c in document["cells"]):
            parts.append(f"attacks: {NOT_ATTACKABLE}")
        if model["failed"]:
            parts.append(f"{FAILED} in {model['failed']} of "
                         f"{sum(c['model'] == spec for c in document['cells'])} cells")
        lines.append(f"{spec}: " + ", ".join(parts))
    return "\n".join(lines)


def _reliance_text(cells: list[dict[str, Any]]) -> list[str]:
    """The summary's part on a model's finished cue-conflict cell among its `cells`: the
    index with its interval over frames."""
    return [f"monocular reliance {(Interval.from_json(value) or NO_VALUE).text(2)}"
            for c in cells if c["kind"] == "cue"
            for value in [c["intervals"]["all"][cue.METRIC]]]


def nonfinite_warnings(document: dict[str, Any]) -> list[str]:
    """One warning per model that predicted NaN or inf at scored pixels of any cell (the
    metrics counted them as wrong): what its output did, over all its cells."""
    lines = []
    for model in document["models"]:
        mine = [c for c in document["cells"] if c["model"] == model["spec"]
                and c["status"] == "ok" and c["kind"] != "cue"]
        scored = sum(frame["pixels"].get("all", 0) for c in mine for frame in c["per_image"])
        bad = sum(c.get(NONFINITE, 0) for c in mine)
        if line := nonfinite_warning(model["spec"], bad, scored):
            lines.append(f"{line}, over {len(mine)} cells")
    return lines


def _group(cell: dict[str, Any]) -> str:
    """What the summary averages a cell under: clean, its family, or its attack and eps."""
    if cell["kind"] == "attack":
        return f"{cell['attack']} eps {cell['eps_255']:g}/255"
    if cell["kind"] == "cue":
        return cue.PERTURBATION
    return cell["family"] or "clean"
