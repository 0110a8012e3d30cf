"""``dicc report``: evaluate given (or shipped) models on data they never saw, and write one
self-contained HTML page and its Markdown twin. It trains nothing.

Its sections are :data:`SECTIONS`, each a :class:`dicc.evaluation.report.measures.ReportSection`
that declares its measurements and its rendering; one loop (:class:`Scorer`) scores every
declared measurement once, through :func:`dicc.evaluation.scoring.runner.evaluate` (the loop of
``dicc eval``), and stores each score with its per-frame metrics as
``OUT/results/<digest>.json`` as soon as it is known, so that ``resume`` continues an
interrupted report. Every table cell carries a 95 % bootstrap interval over frames.

A report is never lost to one model: a model whose code fails or that stops the run gets its
cells marked failed with the reason, every other cell is kept, and the result's ``failures``
hold each such model's first error.

The sections, the failure rules and the frame cache: docs/architecture.md, "``dicc report``".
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
from tqdm import tqdm

from dicc.datasets import DatasetError, parse_dataset_spec
from dicc.datasets.base import StereoDataset
from dicc.datasets.registry import data_paths
from dicc.datasets.sample import Sample
from dicc.devices import pick_device
from dicc.errors import ModelError, ModelStopped, UsageError, checked_timeout, model_timeout
from dicc.evaluation.report import parts as report_parts
from dicc.evaluation.report import perturbations as report_perturbations
from dicc.evaluation.report import reliance as report_reliance
from dicc.evaluation.report import render as report_render
from dicc.evaluation.report import sections as report_sections
from dicc.evaluation.report import targets as report_targets
from dicc.evaluation.report import verdict as report_verdict
from dicc.evaluation.report import verdict_figures as report_verdict_figures
from dicc.evaluation.report.cells import first_frames
from dicc.evaluation.report.domains import (
    MAX_SWEEP_POINTS,
    SWEEPS,
    Domain,
    Sweep,
    cross_domains,
    frames_record,
    open_domain,
    real_domain,
    sweep_domain,
    sweep_values,
    with_frames,
)
from dicc.evaluation.report.measures import Measure, ReportSection, attack_key, no_measures
from dicc.evaluation.report.models import (
    Entry,
    build_entries,
    default_specs,
    parse_trained_on,
)
from dicc.evaluation.robustness.attacks import (
    AttackConfig,
    NotAttackable,
    attack_perturbation,
    is_attackable,
)
from dicc.evaluation.robustness.corruptions import FAMILIES, check_corruption
from dicc.evaluation.scoring.overlap import record_frames, shared_frames_warning
from dicc.evaluation.scoring.runner import environment, evaluate
from dicc.evaluation.scoring.shards import config_from_json, parse_shard
from dicc.evaluation.suites.suite_frames import MIN_FRAMES
from dicc.files import atomic_write, output_lock, refuse_onto_inputs, write_json
from dicc.hub.checkpoint import model_files
from dicc.models.stereo import round_max_disp
from rdsgen import RDSParams
from rdsgen.io import read_params

# Generated frames are no larger than this (H, W): the training data's 256x512 at half size
# (a quarter of the pixels) keeps the default report inside 10 minutes on a 2-core CPU.
MAX_SIZE = (128, 256)
QUICK_MAX_SIZE = (64, 128)
MIN_SIDE = 64  # the regression network's smallest input side
SCORE_FORMAT = 2  # results files before 2 kept no per-frame metrics: not reused
# The default corruptions: one per family, none of the slow ones (glass blur: ~17 s a view).
CORRUPTION_SUBSET = ("gaussian_noise", "defocus_blur", "fog", "jpeg_compression")
CORRUPTION_VIEWS = ("both", "left", "consistent")
ATTACK_METHODS = ("fgsm", "bim", "pgd", "apgd", "stereo")
ATTACK_VIEWS = ("both", "left")


@dataclass(frozen=True)
class ReportConfig:
    """One ``dicc report`` run.

    ``models`` empty: every shipped or planned checkpoint (unshipped ones are listed as not
    available) plus SSD and SGBM. ``data``: extra benchmarks (``NAME:ROOT``) scored on
    ``data_split``. ``rds``: an rdsgen file whose test split is the protocol test set
    (default: fresh frames with the statistics the RDS models were trained on). ``frames``
    of the protocol test set, ``domain_frames`` per other table domain, ``sweep_frames`` per
    sweep point, ``sweep_points`` per axis.
    ``height``/``width``: size of the generated frames (default: the training data's, at most
    128x256 in quick mode). ``real_scale``: real pairs are downscaled by this factor.
    ``threads``: torch CPU threads during the run (0: torch's default). ``labels`` and
    ``trained_on``: ``SPEC=TEXT`` items naming a model's row and what it was trained on (for
    a user's network, whose training data the report cannot read from a checkpoint).
    ``corruptions`` at ``severities`` on the first ``corruption_frames`` frames of the
    protocol test set (0: no corruption section); attacks with budgets ``eps`` (in 1/255 of
    the image range) and ``pgd_steps`` on ``attack_views`` of ``attack_frames`` frames of
    the test statistics at half size (0: no attacks): a gradient step costs about three
    forward passes. ``attack_methods`` and ``corruption_views`` say which attacks and views
    (the quick report: one of each kind). ``cue_frames``: cue-conflict frames of the
    monocular-reliance section (0: none). ``verdict_frames``: the matching suite's frames of
    the verdict section (0: no verdict section), ``invariance_examples`` per property of its
    invariance run (0: none), ``robustness``: a ``dicc robustness`` JSON whose mCE and
    attacks it reads, ``gflops``: whether it counts each model's FLOPs at 384x1280 (a
    forward at that size). ``allow_untrained``: registry models with fresh weights are scored.
    """

    out: str = "report"
    models: tuple[str, ...] = ()
    data: tuple[str, ...] = ()
    data_split: str = "train"
    rds: str | None = None
    quick: bool = False
    frames: int = 12
    domain_frames: int = 4
    sweep_frames: int = 2
    sweep_points: int = 2
    height: int | None = None
    width: int | None = None
    real_scale: int = 4
    motorcycle: bool = True
    seed: int = 1000
    cache: str | None = None
    resume: bool = False
    device: str = "auto"
    threads: int = 0
    labels: tuple[str, ...] = ()
    trained_on: tuple[str, ...] = ()
    corruptions: tuple[str, ...] = CORRUPTION_SUBSET
    severities: tuple[int, ...] = (2, 4)
    corruption_frames: int = 5
    eps: tuple[float, ...] = (2.0, 8.0)
    pgd_steps: int = 2
    attack_frames: int = 5
    attack_views: tuple[str, ...] = ATTACK_VIEWS
    attack_methods: tuple[str, ...] = ATTACK_METHODS
    corruption_views: tuple[str, ...] = CORRUPTION_VIEWS
    cue_frames: int = 8  # cue-conflict frames of the monocular-reliance section (0: none)
    verdict_frames: int = 8  # the verdict's matching-suite frames (0: no verdict section)
    invariance_examples: int = 3  # hypothesis examples per cost-layer property (0: none)
    robustness: str | None = None  # a dicc robustness JSON for the verdict's mCE and attacks
    gflops: bool = True
    allow_untrained: bool = False
    model_timeout: float | None = None  # seconds a model call may take (None: no bound)
    shard: str | None = None  # K/N: score part K of N of the cells into OUT/part.json
    merge: tuple[str, ...] = ()  # parts (folders or part.json files) to render as one report

    @classmethod
    def preset(cls, quick: bool = False, **given: Any) -> ReportConfig:
        """The full or quick defaults, with every ``given`` value that is not None on top."""
        base = QUICK if quick else cls()
        return dataclasses.replace(base, **{k: v for k, v in given.items() if v is not None})

    def validate(self) -> ReportConfig:
        for name in ("frames", "domain_frames", "sweep_frames", "real_scale"):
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
        for name in ("corruption_frames", "attack_frames", "pgd_steps", "cue_frames",
                     "verdict_frames", "invariance_examples"):
            if getattr(self, name) < 0:
                raise UsageError(f"--{name.replace('_', '-')} must be >= 0 (0: no such section), "
                                 f"got {getattr(self, name)}")
        if len(set(self.corruptions)) != len(self.corruptions) or not self.severities:
            raise UsageError("--corruptions must not repeat a name and --severities must name "
                             "at least one severity")
        for name in self.corruptions:
            for severity in self.severities:
                check_corruption(name, severity)
        if not all(0 < eps <= 255 for eps in self.eps) or not self.eps:
            raise UsageError(f"--eps takes budgets in (0, 255] (units of 1/255), got "
                             f"{' '.join(f'{e:g}' for e in self.eps) or 'none'}")
        if self.attack_frames and not self.pgd_steps:
            raise UsageError("--pgd-steps must be at least 1 when attacks run "
                             "(--attack-frames 0 leaves them out)")
        if 0 < self.verdict_frames < MIN_FRAMES:
            raise UsageError(f"--verdict-frames {self.verdict_frames}: at least {MIN_FRAMES} "
                             "frames are needed for an interval over frames (0: no verdict)")
        report_verdict_figures.read_robustness(self.robustness)
        checked_timeout(self.model_timeout)
        if self.shard is not None:
            parse_shard(self.shard)
            if self.merge:
                raise UsageError("--merge and --shard exclude each other: score the parts, "
                                 "then merge them")
        return self

    @property
    def attacks(self) -> list[AttackConfig]:
        """Every attack of the report: method x eps x attacked views (the stereo-consistent
        attack on both views only)."""
        if not self.attack_frames:
            return []
        # Every budget on both views; one view at the largest budget only (for the cost).
        return [AttackConfig(method, eps / 255, steps=self.pgd_steps, views=views,
                             seed=self.seed)
                for views in self.attack_views for method in self.attack_methods
                for eps in self.eps
                if (views == "both" or eps == max(self.eps))
                and (method != "stereo" or views == "both")]


QUICK = ReportConfig(quick=True, frames=2, domain_frames=1, sweep_frames=1, sweep_points=2,
                     real_scale=8, corruptions=("gaussian_noise", "defocus_blur"),
                     severities=(3,), corruption_frames=1, eps=(4.0,), pgd_steps=1,
                     attack_frames=1, attack_views=("both",), cue_frames=3,
                     # The new attacks and views at a quick report's cost: one of each kind.
                     attack_methods=("fgsm", "pgd", "stereo"),
                     corruption_views=("both", "consistent"),
                     # The verdict's matching figures at the least frames of an interval; its
                     # invariance run (a pytest process per model) and its FLOPs (a forward
                     # at 384x1280 per model) only when asked for.
                     verdict_frames=MIN_FRAMES, invariance_examples=0, gflops=False)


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
    corrupted: list[Domain]  # the protocol test set under each corruption, severity, views
    attacked: Domain | None  # the frames the attacks perturb (None: --attack-frames 0)

    @property
    def available(self) -> list[Entry]:
        return [e for e in self.entries if e.available]

    @property
    def table_domains(self) -> list[Domain]:
        return [self.reference, *self.synthetic, *self.real]

    def shows_reference(self, domain: Domain) -> bool:
        """True for a sweep point whose frames are the first ones of the protocol test set
        (the unchanged end of a sweep): its cells are those frames' rows, not scored again."""
        same = with_frames(self.base, self.config.sweep_frames, self.config.seed)
        return (self.reference.generated and not domain.vertical_shift
                and domain.params == same and self.config.sweep_frames <= self.config.frames)


def spec_texts(items: tuple[str, ...], flag: str, specs: list[str]) -> dict[str, str]:
    """``SPEC=TEXT`` items -> {spec: text}; each SPEC must be one of the report's models.

    Both sides may hold ``=`` (a spec's ``?key=value`` options, a label such as ``a=b``), so
    an item is split at the first ``=`` whose left part is one of the models: SPEC is the
    shortest such model, and TEXT everything after it. Without one, the item is refused.
    """
    texts = {}
    for item in items:
        cuts = [i for i, char in enumerate(item) if char == "="]
        spec = next((item[:i] for i in cuts if item[:i] in specs), None)
        if spec is None:
            named = item[:cuts[0]] if cuts else ""
            if not cuts or not named:
                raise UsageError(f"{flag} {item!r}: expected SPEC=TEXT, e.g. mynet:make=MyNet")
            raise UsageError(f"{flag} {item!r}: {named} is not one of the models "
                             f"({', '.join(specs)}); add it to --models")
        text = item[len(spec) + 1:]
        if not text:
            raise UsageError(f"{flag} {item!r}: the text after {spec}= is empty; write "
                             f"{spec}=TEXT")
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
    limit = QUICK_MAX_SIZE if config.quick else MAX_SIZE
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
    # Every severity on both views; one view at the highest severity only (for the cost).
    corrupted = [corrupted_domain(reference, name, severity, views)
                 for views in config.corruption_views for name in config.corruptions
                 for severity in config.severities
                 if views == "both" or severity == max(config.severities)
                 ] if config.corruption_frames else []
    # Frame i is the same scene at any n (rdsgen seeds each frame alone): the other domains
    # render only the frames they score.
    synthetic = cross_domains(with_frames(base, config.domain_frames, config.seed))
    return Plan(config, entries, reference, source, described, base, synthetic, real,
                sweeps, corrupted, attack_domain(base, config) if config.attack_frames else None)


def shared_frames_warnings(plan: Plan) -> list[str]:
    """One line for each model and source of scored frames (the report's generated frames,
    an rdsgen file's split) that holds frames the model trained on
    (:mod:`dicc.evaluation.scoring.overlap`); models without that record in their checkpoint get
    none."""
    config = plan.config
    scored = [(plan.reference, config.frames),
              *((d, config.domain_frames) for d in [*plan.synthetic, *plan.real]),
              *((d, config.sweep_frames) for _, domains in plan.sweeps for d in domains),
              *((d, config.corruption_frames) for d in plan.corrupted)]
    if config.attacks:
        scored.append((plan.attacked, config.attack_frames))
    # The domains of one source score prefixes of the same frames (generated ones: the
    # first frames of --seed's train stream), so the one scoring the most covers the rest.
    sources: dict[str, dict] = {}
    for domain, frames in scored:
        record = frames_record(domain, frames) if frames else None
        if record is None:
            continue
        label = (f"the report's generated RDS frames (--seed {record['seed']})"
                 if domain.generated else f"{domain.spec} ({domain.split} split)")
        if label not in sources or record_frames(record) > record_frames(sources[label]):
            sources[label] = record
    return [line for entry in plan.available for label, record in sources.items()
            if (line := shared_frames_warning(entry.spec, entry.loaded.checkpoint, record,
                                              label))]


def attack_domain(base: RDSParams, config: ReportConfig) -> Domain:
    """Fresh frames of the test statistics at half size (no side below the networks'
    minimum), disparities scaled alike: a gradient attack costs several passes a frame."""
    factor = min(1.0, max(MIN_SIDE / base.height, 2 * MIN_SIDE / base.width, 0.5))
    height, width = round(base.height * factor), round(base.width * factor)
    params = with_frames(base, config.attack_frames, config.seed, height=height, width=width,
                         min_disp=base.min_disp * factor, max_disp=base.max_disp * factor)
    return Domain("attack", "RDS for attacks", f"{config.attack_frames} fresh frame(s) of "
                  f"{height}x{width} px, disparities {params.min_disp:g}-{params.max_disp:g} px "
                  f"(the test statistics at {factor:g} of their size)", params=params)


def corrupted_domain(reference: Domain, name: str, severity: int, views: str) -> Domain:
    """``reference`` under corruption ``name`` at ``severity`` on ``views``."""
    return dataclasses.replace(
        reference, key=f"{name}-{severity}-{views}", label=f"{name} {severity} ({views})",
        note=f"{reference.label} with {name} ({FAMILIES[name]}) at severity {severity} on "
             f"{'both views' if views == 'both' else f'the {views} view'}",
        corruption=name, severity=severity, views=views)



# ---------------------------------------------------------------------------- scoring


class Memo(StereoDataset):
    """``dataset`` whose samples are loaded (generated frames read, corruptions applied)
    once and then served from memory: every model of a report scores the same tensors."""

    def __init__(self, dataset: StereoDataset) -> None:
        self.name, self.splits = dataset.name, dataset.splits
        super().__init__(dataset.split, dataset.max_disp)
        self.dataset = dataset
        self.samples: dict[int, Sample] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def load(self, index: int) -> Sample:
        if index not in self.samples:
            self.samples[index] = self.dataset[index]
        return self.samples[index]


@dataclass
class Scorer:
    """Scores models on domains through the runner's ``evaluate``, one result file each.
    ``total``: frames to score in the whole report (the progress bar's length)."""

    cache: Path
    results: Path
    resume: bool
    total: int
    log: Callable[[str], None]
    seed: int = 0
    done: int = 0
    reused: int = 0
    datasets: dict[str, StereoDataset] = field(default_factory=dict)
    scores: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    memo: tuple[str, Memo] | None = None
    bar: Any = None
    carried: dict[tuple[str, str], dict[str, Any]] | None = None  # --merge: the parts' scores

    def __post_init__(self) -> None:
        # disable=None: no bar when stderr is not a terminal (logs, CI); then a line each.
        self.bar = tqdm(total=self.total, unit="frame", desc="dicc report", disable=None,
                        dynamic_ncols=True)

    def dataset(self, domain: Domain) -> StereoDataset:
        """The frames of ``domain``; those of the domain scored last stay in memory."""
        if domain.key not in self.datasets:
            self.datasets[domain.key] = open_domain(domain, self.cache, self.seed)
        if self.memo is None or self.memo[0] != domain.key:
            self.memo = (domain.key, Memo(self.datasets[domain.key]))
        return self.memo[1]

    def close(self) -> None:
        self.bar.close()

    def score(self, entry: Entry, domain: Domain, frames: int, warmup: int = 0,
              attack: AttackConfig | None = None) -> dict:
        """Pooled and per-image-mean metrics per region, per-frame metrics, runtime and
        memory of ``entry`` on the first ``frames`` frames of ``domain`` (under ``attack``
        when given), at the domain's disparity range. A model that refuses the frames,
        cannot be attacked or whose code fails gets a score with ``failed`` (the reason) and
        no metrics; one whose code failed (``model_failed``) is not stored, so that a
        resumed report tries it again."""
        key = domain.key if attack is None else attack_key(domain.key, attack)
        if self.carried is not None:
            return self._carry(entry, domain, key)
        dataset = self.dataset(domain)
        self._announce(entry, domain, key)
        try:
            if entry.stopped:  # its code stopped the run: not called again
                return self._failed(entry, key, entry.failure)
            return self._score(entry, domain, dataset, key, frames, warmup, attack)
        except ModelError as err:
            self.failed(entry, err)
            return self._failed(entry, key, err)
        finally:
            self.bar.update(min(frames, len(dataset)))

    def measure(self, entry: Entry, measure: Measure) -> dict:
        """The score of ``entry`` for ``measure``: :meth:`score`, or the first rows of the
        score that ``measure.rows_of`` names (scored before it)."""
        if measure.rows_of is None:
            return self.score(entry, measure.domain, measure.frames, measure.warmup,
                              measure.attack)
        clean = self.scores.get((entry.spec, measure.rows_of.key)) or {}
        score = {**(first_frames(clean, measure.frames) or clean), "domain_key": measure.key,
                 "rows_of": measure.rows_of.key}
        self.scores[(entry.spec, measure.key)] = score
        return score

    def failed(self, entry: Entry, error: ModelError) -> None:
        """Record that ``entry``'s code failed with ``error`` (its first failure is kept); one
        that stopped the run (``ModelStopped``) is not called again."""
        entry.failure = entry.failure or error
        entry.stopped = entry.stopped or isinstance(error, ModelStopped)

    def _failed(self, entry: Entry, key: str, error: ModelError | None) -> dict:
        score = {"model_spec": entry.spec, "domain_key": key, "failed": str(error),
                 "model_failed": True, "stopped": entry.stopped}
        self.scores[(entry.spec, key)] = score
        return score

    def _carry(self, entry: Entry, domain: Domain, key: str) -> dict:
        """The score a merged part holds for ``entry`` on ``key``; a failure of its model's
        code recorded as the one-machine run records it."""
        self._announce(entry, domain, key)
        score = self.carried.get((entry.spec, key))
        if score is None:
            raise UsageError(f"--merge: no part holds {entry.spec} on {key}: the parts are of "
                             "another report")
        if score.get("model_failed"):
            self.failed(entry, (ModelStopped if score.get("stopped") else ModelError)(
                score["failed"]))
        self.reused += 1
        self.scores[(entry.spec, key)] = score
        return score

    def _stored(self, path: Path) -> dict | None:
        """The score that ``path`` holds for a resumed report; None when there is none, or when
        the file is no score (not a JSON object: written by something else, or damaged), which
        is then scored again and replaced, with a note."""
        if not path.is_file():
            return None
        try:
            stored = json.loads(path.read_bytes())
        except (OSError, ValueError, RecursionError):  # JSONDecodeError, UnicodeDecodeError
            stored = None
        if isinstance(stored, dict) and "model_spec" in stored:
            return stored
        self.log(f"note: {path} is not a result file of dicc report (not a score in JSON); "
                 "scoring it again")
        return None

    def _score(self, entry: Entry, domain: Domain, dataset: StereoDataset, key: str,
               frames: int, warmup: int, attack: AttackConfig | None) -> dict:
        loaded, note = entry.at(round_max_disp(dataset.max_disp))
        identity = {
            "format": SCORE_FORMAT,
            "model": {"spec": entry.spec, "config": loaded.config,
                      "checkpoint": (loaded.checkpoint or {}).get("id")},
            "domain": domain.identity(), "frames": frames, "warmup": warmup, "seed": self.seed,
            "attack": None if attack is None else dataclasses.asdict(attack),
        }
        digest = hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode())
        path = self.results / f"{digest.hexdigest()[:20]}.json"
        if self.resume and (stored := self._stored(path)) is not None:
            self.reused += 1
            score = stored
        elif attack is not None and not is_attackable(loaded):
            # Stored like a score: a resumed run knows it without building the attack.
            score = {**identity, "model_spec": entry.spec, "domain_key": key,
                     "failed": "not attackable by gradient", "not_attackable": True}
            write_json(path, score)
        else:
            perturb = None if attack is None else attack_perturbation(attack)
            try:
                result = evaluate(loaded, dataset, limit=frames, warmup=warmup, perturb=perturb)
            except DatasetError:
                raise  # bad data: the user's to fix, as in dicc eval
            except NotAttackable as err:  # its gradient is hidden: for good, so stored
                score = {**identity, "model_spec": entry.spec, "domain_key": key,
                         "failed": str(err), "not_attackable": True}
                write_json(path, score)
            except UsageError as err:  # this model cannot run on these frames (too small...)
                score = {"model_spec": entry.spec, "domain_key": key, "failed": str(err)}
                self.scores[(entry.spec, key)] = score
                return score
            else:
                score = {
                    **identity, "model_spec": entry.spec, "domain_key": key,
                    "run_max_disp": loaded.max_disp, "note": note,
                    "evaluated": len(result.per_image), "size": result.per_image[0]["size"],
                    "pooled": result.pooled, "per_image_mean": result.per_image_mean,
                    "runtime": result.runtime, "memory": result.memory,
                    # Rows without their file path: it names this machine's cache, and
                    # the frame's name and index already identify it.
                    "per_image": [{k: v for k, v in row.items() if k != "path"}
                                  for row in result.per_image],
                }
                write_json(path, score)
        self.scores[(entry.spec, key)] = score
        return score

    def _announce(self, entry: Entry, domain: Domain, key: str) -> None:
        self.done += 1
        what = f"{entry.spec} on {domain.label}{key[len(domain.key):]}"
        if self.bar.disable:
            self.log(f"[{self.done}] {what}")
        else:
            self.bar.set_postfix_str(what, refresh=False)


# ---------------------------------------------------------------------------- the run


@dataclass
class ReportResult:
    """What a report wrote, its time and evaluations; ``failures``: the first error of each
    model whose code failed (its cells are marked failed in the report)."""

    paths: dict[str, Path]
    seconds: float
    evaluations: int
    reused: int
    failures: list[ModelError] = field(default_factory=list)


SECTIONS: tuple[ReportSection, ...] = (
    ReportSection("RDS tables", report_sections.rds_measures,
                  lambda plan, scorer: report_sections.rds_tables(plan, scorer.scores)),
    ReportSection("cross-domain", report_sections.cross_measures,
                  lambda plan, scorer: report_sections.cross_domain(plan, scorer.scores).add(
                      report_targets.table(plan, scorer.scores))),
    ReportSection("sweeps", report_sections.sweep_measures,
                  lambda plan, scorer: report_sections.robustness(plan, scorer.scores)),
    ReportSection("corruptions", report_perturbations.corruption_measures,
                  report_perturbations.corruption_section),
    ReportSection("attacks", report_perturbations.attack_measures,
                  lambda plan, scorer: report_perturbations.attacks(plan, scorer.scores)),
    report_reliance.SECTION,
    ReportSection("pictures", no_measures, report_sections.pictures),
    ReportSection("resources", no_measures,
                  lambda plan, scorer: report_sections.resources(plan, scorer.scores)),
    report_verdict.SECTION,  # after 4c and the cells it reads
)


def declared(plan: Plan) -> dict[str, list[Measure]]:
    """Each section's measures by its name, in the order of :data:`SECTIONS`; a measure that
    an earlier section declared already (the same key) is left out: it is scored once."""
    seen: set[str] = set()
    measures = {}
    for section in SECTIONS:
        mine = [m for m in section.measures(plan) if m.key not in seen]
        seen.update(m.key for m in mine)
        measures[section.name] = mine
    return measures


def _first_frame(dataset: StereoDataset) -> StereoDataset:
    """``dataset`` once its first frame has loaded: unreadable images fail here."""
    dataset[0]
    return dataset


def _stderr(line: str) -> None:
    print(f"dicc report: {line}", file=sys.stderr, flush=True)


def run_report(config: ReportConfig, log: Callable[[str], None] = _stderr) -> ReportResult:
    """Resolve models and data of ``config``, score everything, write the report."""
    config.validate()
    threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    merge = None
    if config.merge:
        fields, expected, carried = report_parts.read_parts(config.merge)
        config = config_from_json(ReportConfig, fields, out=config.out, shard=None,
                                  merge=config.merge, resume=False)
        merge = (expected, carried)
    try:
        # One report at a time per folder: a second one onto it would mix or replace files.
        with output_lock(config.out, "--out", "dicc report"), \
                model_timeout(config.model_timeout):
            return _run(config, log, merge)
    finally:
        torch.set_num_threads(threads)


def _run(config: ReportConfig, log: Callable[[str], None],
         merge: tuple[dict[str, Any], dict[tuple[str, str], dict]] | None) -> ReportResult:
    """The report of ``config``; ``merge``: (settings, scores by cell) of the parts it is
    rendered from instead of scoring."""
    start = time.perf_counter()
    device = pick_device(config.device)
    specs = list(config.models) or default_specs()
    refuse_onto_inputs(
        [*(("--models", path) for spec in specs for path in model_files(spec)),
         *(("--data", path) for spec in config.data for path in data_paths(spec)),
         # --rds names a file; a folder there is refused by reading it, with its own words.
         ("--rds", config.rds if config.rds and os.path.isfile(config.rds) else None),
         ("--robustness-json", config.robustness)],
        folders=[("--out", Path(config.out).expanduser())])
    trained_on = parse_trained_on(spec_texts(config.trained_on, "--trained-on", specs))
    entries = build_entries(specs, device, spec_texts(config.labels, "--model-label", specs),
                            trained_on, config.allow_untrained)
    plan = make_plan(config, entries)
    if merge is not None:
        report_parts.check_same_models(merge[0], report_parts.settings(config, entries))
    out = Path(config.out).expanduser()
    available = plan.available
    cache = Path(config.cache).expanduser() if config.cache else default_cache()
    # Bad user data fails now, before minutes of work; their frame counts size the bar.
    real = [len(_first_frame(open_domain(domain, cache))) for domain in plan.real]
    for line in shared_frames_warnings(plan):
        log(f"warning: {line}")
    sizes = {domain.key: count for domain, count in zip(plan.real, real, strict=True)}
    measures = declared(plan)
    cells = [(entry, m) for ms in measures.values() for m in ms for entry in available]
    shard = None if config.shard is None else parse_shard(config.shard)
    if shard is not None:  # its round-robin share of the cells scored, not the rows_of ones
        cells = shard.cells([(entry, m) for entry, m in cells if m.rows_of is None])
    todo = {(entry.spec, m.key) for entry, m in cells}
    scorer = Scorer(cache, out / "results", config.resume,
                    0 if merge else sum(m.scored(sizes) for _, m in cells), log,
                    seed=config.seed, carried=None if merge is None else merge[1])
    timings: dict[str, float] = {}

    def timed(name: str, work: Callable[[], Any]) -> Any:
        begin = time.perf_counter()
        value = work()
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - begin
        return value

    try:
        for section in SECTIONS:  # every measurement first, so that a render sees them all
            timed(section.name, lambda mine=measures[section.name]: [
                scorer.measure(entry, measure) for measure in mine for entry in available
                if (entry.spec, measure.key) in todo])
    finally:
        scorer.close()
    if shard is not None:
        path = report_parts.write_part(out, shard, config, entries,
                                       [scorer.scores[(e.spec, m.key)] for e, m in cells])
        return ReportResult({"part": path}, time.perf_counter() - start, scorer.done,
                            scorer.reused, [e.failure for e in entries if e.failure])
    sections = [timed(section.name, lambda section=section: section.render(plan, scorer))
                for section in SECTIONS]
    seconds = time.perf_counter() - start
    env = environment(device)
    document = report_render.Document(
        "Stereo generalization report" + (" (quick)" if config.quick else ""),
        report_sections.preamble(plan, env, seconds, timings, scorer.reused), sections,
    )
    paths = report_render.write(document, out)
    if config.verdict_frames:  # the verdict's table alone, for docs/results.md
        paths["verdict"] = atomic_write(out / report_verdict.FILE, lambda file: file.write(
            report_verdict.markdown(plan, scorer.scores).encode()))
    paths["json"] = write_json(out / "report.json", {
        "format": "dicc-report/1", **env, "seconds": seconds, "timings_s": timings,
        "config": dataclasses.asdict(config), "reference": plan.reference_source,
        "models": [{"spec": e.spec, "trained_on": e.trained_on, "missing": e.missing,
                    "failed": None if e.failure is None else str(e.failure)} for e in entries],
        "scores": list(scorer.scores.values()),
    })
    return ReportResult(paths, seconds, scorer.done, scorer.reused,
                        [e.failure for e in entries if e.failure is not None])
