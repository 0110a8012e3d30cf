"""``dicc report``: evaluate given (or shipped) models on data they never saw, and write one
self-contained HTML page and its Markdown twin. It trains nothing.

Sections (built in :mod:`dicc.evaluation.report.sections`):

1. the paper's RDS table under both protocols of the training issue (trained on RDS;
   zero-shot from the photo domain), the paper's numbers beside ours;
2. cross-domain tables: RDS with other statistics, the photo texture, real pairs (the
   Motorcycle pair, any ``--data`` benchmark);
3. robustness sweeps (noise, contrast ratio, dot density, vertical misalignment,
   anti-correlation) as line plots;
4. pictures as in the paper's figures, with the post-softmax cost curves of two pixels;
5. parameters, runtime and memory per model.

Every score comes from :func:`dicc.evaluation.runner.evaluate` (the loop of ``dicc eval``)
and is stored as ``OUT/results/<digest>.json`` as soon as it is known; ``resume`` reuses
those files, so an interrupted report continues where it stopped. Generated RDS frames are
kept in a cache folder (``cache``, default ``$XDG_CACHE_HOME/dicc/report``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from dicc.datasets import DatasetError, parse_dataset_spec
from dicc.datasets.base import StereoDataset
from dicc.devices import pick_device
from dicc.errors import UsageError
from dicc.evaluation.report import render as report_render
from dicc.evaluation.report import sections as report_sections
from dicc.evaluation.report.domains import (
    MAX_SWEEP_POINTS,
    SWEEPS,
    Domain,
    Sweep,
    cross_domains,
    open_domain,
    real_domain,
    sweep_domain,
    sweep_values,
    with_frames,
)
from dicc.evaluation.report.models import Entry, build_entries, default_specs
from dicc.evaluation.runner import environment, evaluate
from dicc.files import write_json
from dicc.models.stereo import round_max_disp
from rdsgen import RDSParams
from rdsgen.io import read_params

QUICK_MAX_SIZE = (128, 256)  # quick mode renders RDS frames no larger than this (H, W)
MIN_SIDE = 64  # the regression network's smallest input side


@dataclass(frozen=True)
class ReportConfig:
    """One ``dicc report`` run.

    ``models`` empty: every shipped or planned checkpoint (unshipped ones are listed as not
    available) plus SSD and SGBM. ``data``: extra benchmarks (``NAME:ROOT``) scored on
    ``data_split``. ``rds``: an rdsgen file whose test split is the protocol test set
    (default: fresh frames with the statistics the RDS models were trained on). ``frames``
    per table domain, ``sweep_frames`` per sweep point, ``sweep_points`` per axis.
    ``height``/``width``: size of the generated frames (default: the training data's, at most
    128x256 in quick mode). ``real_scale``: real pairs are downscaled by this factor.
    ``threads``: torch CPU threads during the run (0: torch's default). ``labels`` and
    ``trained_on``: ``SPEC=TEXT`` items naming a model's row and what it was trained on (for
    a user's network, whose training data the report cannot read from a checkpoint).
    """

    out: str = "report"
    models: tuple[str, ...] = ()
    data: tuple[str, ...] = ()
    data_split: str = "train"
    rds: str | None = None
    quick: bool = False
    frames: int = 20
    sweep_frames: int = 8
    sweep_points: int = MAX_SWEEP_POINTS
    height: int | None = None
    width: int | None = None
    real_scale: int = 1
    motorcycle: bool = True
    seed: int = 1000
    cache: str | None = None
    resume: bool = False
    device: str = "auto"
    threads: int = 0
    labels: tuple[str, ...] = ()
    trained_on: tuple[str, ...] = ()

    @classmethod
    def preset(cls, quick: bool = False, **given: Any) -> ReportConfig:
        """The full or quick defaults, with every ``given`` value that is not None on top."""
        base = QUICK if quick else cls()
        return dataclasses.replace(base, **{k: v for k, v in given.items() if v is not None})

    def validate(self) -> ReportConfig:
        for name in ("frames", "sweep_frames", "real_scale"):
            if getattr(self, name) < 1:
                flag = "--" + name.replace("_", "-")
                raise UsageError(f"{flag} must be at least 1, got {getattr(self, name)}")
        if not 2 <= self.sweep_points <= MAX_SWEEP_POINTS:
            raise UsageError(f"--sweep-points must be in 2..{MAX_SWEEP_POINTS}, "
                             f"got {self.sweep_points}")
        for name in ("height", "width"):
            value = getattr(self, name)
            if value is not None and value < MIN_SIDE:
                raise UsageError(f"--{name} {value} is too small: the networks need at least "
                                 f"{MIN_SIDE} px")
        if self.seed < 0:
            raise UsageError(f"--seed must be >= 0, got {self.seed}")
        if self.threads < 0:
            raise UsageError(f"--threads must be >= 0 (0: torch's default), got {self.threads}")
        return self


QUICK = ReportConfig(quick=True, frames=3, sweep_frames=2, sweep_points=3, real_scale=4)


def default_cache() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser() / "dicc" / "report"


# ---------------------------------------------------------------------------- the plan


@dataclass
class Plan:
    """What a report scores: the models, the protocol test set (``reference``), the
    cross-domain columns, and the domains of each sweep point."""

    config: ReportConfig
    entries: list[Entry]
    reference: Domain
    reference_source: str
    reference_params: RDSParams  # what the protocol test set's frames are like
    base: RDSParams  # the generated frames: the reference statistics at the report's size
    synthetic: list[Domain]
    real: list[Domain]
    sweeps: list[tuple[Sweep, list[Domain]]]

    @property
    def available(self) -> list[Entry]:
        return [e for e in self.entries if e.available]

    @property
    def table_domains(self) -> list[Domain]:
        return [self.reference, *self.synthetic, *self.real]


def spec_texts(items: tuple[str, ...], flag: str, specs: list[str]) -> dict[str, str]:
    """``SPEC=TEXT`` items -> {spec: text}; each SPEC must be one of the report's models."""
    texts = {}
    for item in items:
        spec, sep, text = item.rpartition("=")
        if not sep or not spec or not text:
            raise UsageError(f"{flag} {item!r}: expected SPEC=TEXT, e.g. mynet:make=MyNet")
        if spec not in specs:
            raise UsageError(f"{flag} {item!r}: {spec} is not one of the models "
                             f"({', '.join(specs)}); add it to --models")
        texts[spec] = text
    return texts


def reference_params(config: ReportConfig, entries: list[Entry]) -> tuple[RDSParams, str]:
    """The statistics of the protocol test set, and where they come from."""
    if config.rds:
        try:
            return read_params(config.rds), f"the test split of {config.rds}"
        except (OSError, UsageError) as err:
            raise DatasetError(f"--rds {config.rds}: not a readable rdsgen file ({err})") from None
    for entry in entries:
        if entry.trained_on == "rds" and entry.train_params:
            try:
                params = RDSParams.from_dict(entry.train_params)
            except UsageError:
                continue  # written by another rdsgen version
            return params, f"the training data of {entry.spec}"
    return RDSParams(), "rdsgen's defaults (no RDS-trained model among the models)"


def make_plan(config: ReportConfig, entries: list[Entry]) -> Plan:
    """Decide every domain of the report from ``config`` and the models' training data."""
    params, source = reference_params(config, entries)
    limit = QUICK_MAX_SIZE if config.quick else (params.height, params.width)
    height = config.height or min(params.height, limit[0])
    width = config.width or min(params.width, limit[1])
    base = with_frames(params, config.frames, config.seed, height=height, width=width)
    if config.rds:
        reference = Domain("rds", "RDS test split", f"the first {config.frames} frame(s) of "
                           f"the test split of {config.rds}", spec=config.rds, split="test")
    else:
        reference = Domain("rds", "RDS", f"{config.frames} fresh frame(s) (seed {config.seed}) "
                           f"with the statistics of {source}", params=base)
    specs = [("motorcycle", "train")] if config.motorcycle else []
    specs += [(spec, config.data_split) for spec in config.data]
    real, keys = [], set()
    for spec, split in specs:
        name = parse_dataset_spec(spec)[0]  # an unknown dataset fails here, before any work
        key = name if name not in keys else f"{name}-{len(keys)}"
        keys.add(key)
        real.append(real_domain(spec, split, config.real_scale, key))
    sweep_base = with_frames(base, config.sweep_frames, config.seed)
    sweeps = [(sweep, [sweep_domain(sweep, v, sweep_base)
                       for v in sweep_values(sweep, config.sweep_points)]) for sweep in SWEEPS]
    described = params if config.rds else base
    return Plan(config, entries, reference, source, described, base, cross_domains(base), real,
                sweeps)


# ---------------------------------------------------------------------------- scoring


@dataclass
class Scorer:
    """Scores models on domains through the runner's ``evaluate``, one result file each."""

    cache: Path
    results: Path
    resume: bool
    total: int
    log: Callable[[str], None]
    done: int = 0
    reused: int = 0
    datasets: dict[str, StereoDataset] = field(default_factory=dict)
    scores: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)

    def dataset(self, domain: Domain) -> StereoDataset:
        if domain.key not in self.datasets:
            self.datasets[domain.key] = open_domain(domain, self.cache)
        return self.datasets[domain.key]

    def score(self, entry: Entry, domain: Domain, frames: int, warmup: int = 0) -> dict:
        """Pooled and per-image-mean metrics per region, runtime and memory of ``entry`` on
        the first ``frames`` frames of ``domain``, at the domain's disparity range. A model
        that refuses the frames gets a score with ``failed`` (the reason) and no metrics."""
        dataset = self.dataset(domain)
        loaded, note = entry.at(round_max_disp(dataset.max_disp))
        identity = {
            "model": {"spec": entry.spec, "config": loaded.config,
                      "checkpoint": (loaded.checkpoint or {}).get("id")},
            "domain": domain.identity(), "frames": frames, "warmup": warmup,
        }
        digest = hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode())
        path = self.results / f"{digest.hexdigest()[:20]}.json"
        self.done += 1
        self.log(f"[{self.done}/{self.total}] {entry.spec} on {domain.label}")
        if self.resume and path.is_file():
            self.reused += 1
            score = json.loads(path.read_text())
        else:
            try:
                result = evaluate(loaded, dataset, limit=frames, warmup=warmup)
            except DatasetError:
                raise  # bad data: the user's to fix, as in dicc eval
            except UsageError as err:  # this model cannot run on these frames (too small...)
                score = {"model_spec": entry.spec, "domain_key": domain.key, "failed": str(err)}
                self.scores[(entry.spec, domain.key)] = score
                return score
            score = {
                **identity, "model_spec": entry.spec, "domain_key": domain.key,
                "run_max_disp": loaded.max_disp, "note": note,
                "evaluated": len(result.per_image), "size": result.per_image[0]["size"],
                "pooled": result.pooled, "per_image_mean": result.per_image_mean,
                "runtime": result.runtime, "memory": result.memory,
            }
            write_json(path, score)
        self.scores[(entry.spec, domain.key)] = score
        return score


# ---------------------------------------------------------------------------- the run


@dataclass
class ReportResult:
    paths: dict[str, Path]
    seconds: float
    evaluations: int
    reused: int


def _stderr(line: str) -> None:
    print(f"dicc report: {line}", file=sys.stderr, flush=True)


def run_report(config: ReportConfig, log: Callable[[str], None] = _stderr) -> ReportResult:
    """Resolve models and data of ``config``, score everything, write the report."""
    config.validate()
    threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        return _run(config, log)
    finally:
        torch.set_num_threads(threads)


def _run(config: ReportConfig, log: Callable[[str], None]) -> ReportResult:
    start = time.perf_counter()
    device = pick_device(config.device)
    specs = list(config.models) or default_specs()
    entries = build_entries(specs, device, spec_texts(config.labels, "--model-label", specs),
                            spec_texts(config.trained_on, "--trained-on", specs))
    plan = make_plan(config, entries)
    out = Path(config.out).expanduser()
    available = plan.available
    points = sum(len(domains) for _, domains in plan.sweeps)
    scorer = Scorer(Path(config.cache).expanduser() if config.cache else default_cache(),
                    out / "results", config.resume,
                    len(available) * (len(plan.table_domains) + points), log)
    for domain in plan.real:  # bad user data fails now, before minutes of work
        scorer.dataset(domain)[0]
    timings: dict[str, float] = {}

    def timed(name: str, work: Callable[[], Any]) -> Any:
        begin = time.perf_counter()
        value = work()
        timings[name] = time.perf_counter() - begin
        return value

    def tables() -> None:
        for domain in plan.table_domains:
            warmup = 1 if domain is plan.reference or domain in plan.real else 0
            for entry in available:
                scorer.score(entry, domain, config.frames, warmup)

    def sweeps() -> None:
        for _, domains in plan.sweeps:
            for domain in domains:
                for entry in available:
                    scorer.score(entry, domain, config.sweep_frames)

    timed("tables", tables)
    timed("sweeps", sweeps)
    sections = [
        report_sections.rds_tables(plan, scorer.scores),
        report_sections.cross_domain(plan, scorer.scores),
        report_sections.robustness(plan, scorer.scores),
        timed("pictures", lambda: report_sections.pictures(plan, scorer)),
        report_sections.resources(plan, scorer.scores),
    ]
    seconds = time.perf_counter() - start
    env = environment(device)
    document = report_render.Document(
        "DICC generalization report" + (" (quick)" if config.quick else ""),
        report_sections.preamble(plan, env, seconds, timings, scorer.reused), sections,
    )
    paths = report_render.write(document, out)
    paths["json"] = write_json(out / "report.json", {
        "format": "dicc-report/1", **env, "seconds": seconds, "timings_s": timings,
        "config": dataclasses.asdict(config), "reference": plan.reference_source,
        "models": [{"spec": e.spec, "trained_on": e.trained_on, "missing": e.missing}
                   for e in entries],
        "scores": list(scorer.scores.values()),
    })
    return ReportResult(paths, seconds, scorer.done, scorer.reused)
