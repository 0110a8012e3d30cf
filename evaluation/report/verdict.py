"""Section "The verdict: which networks match" of ``dicc report``: one row per model with
every figure the project has on whether a network matches the views or reads depth from one
picture, each with its 95 % interval over frames where it is an aggregate, and a sentence per
column saying what it measures. It states numbers; it ranks nothing.

It reuses what the report scores: the protocol test set's accuracy and warm runtime (the RDS
tables' cells), the monocular-reliance index of section 4c, the Motorcycle cell. It measures
at render time, as section 4c does: the matching suite's figures on the suite's random-dot
frames drawn from the report's seed (:mod:`dicc.evaluation.suites.matching_figures`), the
invariance suite's cost-layer verdicts (a pytest run of
:mod:`dicc.evaluation.suites.invariance_suite` on the model, its verdicts read back as
:class:`dicc.evaluation.suites.certificate.Verdict`), the FLOPs of one forward at 384x1280
(:mod:`dicc.evaluation.scoring.flops`, cached in the frame cache). It reads mCE and the
attacks' EPE from a ``dicc robustness`` JSON (``robustness``). A figure that could not be
measured is NOT TESTED with the reason. The rows are stored with the scores (key
:data:`KEY`); :func:`markdown` writes the table with the command that reproduces it
(``OUT/verdict.md``, for docs/results.md).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from torch import Tensor, nn

from dicc.errors import ModelError, UsageError
from dicc.evaluation.report import reliance as report_reliance
from dicc.evaluation.report.cells import interval, runtime
from dicc.evaluation.report.measures import Measure, ReportSection
from dicc.evaluation.report.models import Entry
from dicc.evaluation.report.render import Document, Paragraph, Section, Table, to_markdown
from dicc.evaluation.scoring import flops
from dicc.evaluation.scoring.statistics import Interval, compare
from dicc.evaluation.suites.certificate import FAIL, NOT_TESTED, PASS, Verdict
from dicc.evaluation.suites.matching_figures import (
    bad3,
    by_condition,
    condition_pairs,
    frame_bad3,
    mean_change,
)
from dicc.evaluation.suites.model_process import Hosted, predict
from dicc.evaluation.suites.suite_frames import Frame, FrameOptions, make_frames
from dicc.models.stereo import round_max_disp

if TYPE_CHECKING:
    from dicc.evaluation.report.run import Plan, ReportConfig, Scorer

KEY = "verdict"  # the scores' key of a model's verdict row
FILE = "verdict.md"
TITLE = "7. The verdict: which networks match"
MOTORCYCLE = "motorcycle"  # the key of the Motorcycle pair's domain
ROBUSTNESS_FORMAT = "dicc-robustness/"  # a dicc robustness JSON's format, any version
COST_LAYER = "invariance"  # the invariance suite's cost layer (its suite name in verdicts)
# The output layer's tests, left out of the invariance run: they need no exposed cost.
OUTPUT_LAYER = ("test_disparity_follows_the_right_view", "test_disparity_moves_with_both_views")


@dataclass(frozen=True)
class Figure:
    """One cell: ``text`` (a value and its interval) or, with ``reason``, NOT TESTED;
    ``interval`` where the figure is an aggregate over frames."""

    text: str = ""
    reason: str = ""
    interval: Interval | None = None

    def cell(self) -> str:
        """The table's text: the figure, or ``NOT TESTED: reason``."""
        return f"{NOT_TESTED}: {self.reason}" if self.reason else self.text

    def as_dict(self) -> dict[str, Any]:
        return {"text": self.text, "reason": self.reason,
                "interval": None if self.interval is None else self.interval.as_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Figure:
        found = data.get("interval")
        return cls(data["text"], data["reason"], None if found is None else Interval(**found))


def untested(reason: str) -> Figure:
    """A figure that could not be measured, and why."""
    return Figure(reason=reason)


def measured(value: Interval, digits: int = 2, why_none: str = "no finite value") -> Figure:
    """``value`` as a cell with its interval; NOT TESTED (``why_none``) without a value."""
    if not math.isfinite(value.estimate):
        return untested(why_none)
    return Figure(value.text(digits), interval=value)


@dataclass
class Context:
    """What the columns read: the plan, the scores, the matching suite's frames, the
    robustness document (None: no ``robustness`` JSON named) and each model's matching
    figures (:func:`matching_figures`, by spec)."""

    plan: Plan
    scorer: Scorer
    frames: list[Frame]
    robustness: dict[str, Any] | None
    figures: dict[str, dict[str, Figure]] = field(default_factory=dict)

    def score(self, entry: Entry, key: str) -> dict[str, Any] | None:
        return self.scorer.scores.get((entry.spec, key))


def score_figure(score: dict[str, Any] | None, metric: str, digits: int = 2) -> Figure:
    """A report cell's pooled ``metric`` with its interval, or why there is none."""
    if not score:
        return untested("not scored")
    if score.get("failed"):
        return untested(score["failed"])
    return measured(interval(score, metric), digits)


# ---------------------------------------------------------------------------- the columns


def _parameters(ctx: Context, entry: Entry) -> Figure:
    return Figure(f"{entry.parameters:,}")


def _gflops(ctx: Context, entry: Entry) -> Figure:
    if not isinstance(entry.loaded.model, nn.Module):
        return untested("runs no torch operators to count (classical, or an ONNX graph)")
    if not ctx.plan.config.gflops:
        return untested("left out (--no-gflops; the quick report's default)")
    if entry.stopped:
        return untested(f"its code failed: {entry.failure}")
    try:
        loaded, note = entry.at(flops.MAX_DISP)
        cache = None
        if loaded.source in ("registry", "checkpoint", "pretrained"):  # the config is the net
            digest = hashlib.sha256(json.dumps([loaded.config, flops.SIZE, loaded.max_disp],
                                               sort_keys=True, default=str).encode())
            cache = Path(ctx.scorer.cache) / "flops" / f"{digest.hexdigest()[:20]}.json"
        if cache is not None and cache.is_file():
            count = json.loads(cache.read_text())["flops"]
        else:
            count = flops.forward_flops(loaded)
            if cache is not None:
                cache.parent.mkdir(parents=True, exist_ok=True)
                cache.write_text(json.dumps({"flops": count}))
    except UsageError as err:
        return untested(f"cannot run at {flops.SIZE[0]}x{flops.SIZE[1]}: {err}")
    except ModelError as err:
        ctx.scorer.failed(entry, err)
        return untested(f"its code failed: {err}")
    if not count:  # SGBM's OpenCV, SSD's elementwise differences
        return untested("no convolution or matrix product ran through torch (the counter "
                        "counts no other work)")
    return Figure(f"{count / 1e9:.1f}" + (f" ({note})" if note else ""))


def _latency(ctx: Context, entry: Entry) -> Figure:
    score = ctx.score(entry, ctx.plan.reference.key)
    if not score or score.get("failed") or "runtime" not in score:
        return untested((score or {}).get("failed") or "not scored")
    return measured(runtime(score), 1)


def _rds(metric: str, digits: int) -> Callable[[Context, Entry], Figure]:
    def column(ctx: Context, entry: Entry) -> Figure:
        return score_figure(ctx.score(entry, ctx.plan.reference.key), metric, digits)
    return column


def matching_outputs(entry: Entry, frames: list[Frame], options: FrameOptions
                     ) -> dict[str, list[np.ndarray]] | str:
    """``entry``'s (H, W) disparities on ``frames`` under each condition of the matching
    suite (:func:`condition_pairs`), or why there are none (a ModelError propagates)."""
    if entry.stopped:
        return f"its code failed: {entry.failure}"
    try:
        loaded, _ = entry.at(round_max_disp(math.ceil(options.high)))

        def on_device(left: Tensor, right: Tensor) -> dict[str, Any]:
            return loaded(left.to(loaded.device), right.to(loaded.device))

        hosted = Hosted(loaded.model, on_device, loaded)
        return by_condition(predict(hosted, condition_pairs(frames)), len(frames))
    except UsageError as err:  # e.g. frames smaller than the network accepts
        return f"cannot run on {options.height}x{options.width} frames: {err}"


def matching_figures(disps: dict[str, list[np.ndarray]] | str, frames: list[Frame]
                     ) -> dict[str, Figure]:
    """The matching suite's figures from ``disps`` (:func:`matching_outputs`): bad-3 on the
    random dots (percent), the rise of bad-3 (points) with an anti-correlated and with an
    unrelated right view over the paired frames (a paired interval over frames), and the
    mean |change| of the disparity (px) when the right view is replaced by an unrelated one."""
    if isinstance(disps, str):
        return dict.fromkeys(("accuracy", "anticorrelated", "uncorrelated", "binocular"),
                             untested(disps))
    paired, pixels, _ = frame_bad3(disps["paired"], frames)
    figures = {"accuracy": measured(bad3(disps["paired"], frames)[0], 1)}
    for condition in ("anticorrelated", "uncorrelated"):
        values, _, _ = frame_bad3(disps[condition], frames)
        figures[condition] = measured(compare(values, paired, pixels).difference, 1)
    figures["binocular"] = measured(mean_change(disps["paired"], disps["uncorrelated"]))
    return figures


def invariance_verdicts(spec: str, config: ReportConfig) -> list[Verdict] | str:
    """The invariance suite's cost-layer verdicts of model ``spec`` (a pytest run in a
    process of its own, ``invariance_examples`` examples a property, frames from the report's
    seed), or why there are none."""
    with tempfile.TemporaryDirectory(prefix="dicc-verdict-") as folder:
        path = Path(folder) / "verdicts.json"
        command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                   "--noconftest", "-o", "addopts=", "--pyargs",
                   "dicc.evaluation.suites.invariance_suite", "-m", "invariance",
                   "-k", " and ".join(f"not {name}" for name in OUTPUT_LAYER),
                   "--stereo-model", spec, "--stereo-seed", str(config.seed),
                   "--invariance-examples", str(config.invariance_examples),
                   "--stereo-allow-untested", "--stereo-json", str(path)]
        if config.model_timeout:
            command += ["--stereo-timeout", f"{config.model_timeout:g}"]
        # The report's import path (a user's package beside it) is the suite's too.
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
        if not path.is_file():
            lines = (done.stdout + done.stderr).strip().splitlines()
            return f"the suite's run ended without verdicts ({lines[-1] if lines else 'no output'})"
        verdicts = [Verdict.from_dict(v) for v in json.loads(path.read_text())["verdicts"]]
    return [v for v in verdicts if v.suite == COST_LAYER]


def invariance_figure(verdicts: list[Verdict] | str) -> Figure:
    """The cost layer's verdicts as one cell: the properties under PASS, FAIL, NOT TESTED."""
    if isinstance(verdicts, str):
        return untested(verdicts)
    parts = []
    for kind in (PASS, FAIL, NOT_TESTED):
        names = [v.property for v in verdicts if v.verdict == kind]
        if names:
            parts.append(f"{kind}: {', '.join(names)}")
    return Figure("; ".join(parts)) if parts else untested("the suite gave no verdict")


def _invariance(ctx: Context, entry: Entry) -> Figure:
    if not entry.loaded.capabilities.matching_cost:
        return untested("exposes no features()/matching_cost(): the cost layer does not apply")
    if not ctx.plan.config.invariance_examples:
        return untested("left out (--invariance-examples 0)")
    return invariance_figure(invariance_verdicts(entry.spec, ctx.plan.config))


def _reliance(ctx: Context, entry: Entry) -> Figure:
    if not ctx.plan.config.cue_frames:
        return untested("left out (--cue-frames 0)")
    row = ctx.score(entry, report_reliance.KEY) or {}
    why = row.get("failed") or row.get("reason")
    if why:
        return untested(why)
    return measured(report_reliance.index_of(row))


def _motorcycle(ctx: Context, entry: Entry) -> Figure:
    if not any(domain.key == MOTORCYCLE for domain in ctx.plan.real):
        return untested("left out (--no-motorcycle)")
    score = ctx.score(entry, MOTORCYCLE)
    epe, bad = score_figure(score, "epe"), score_figure(score, "bad_3", 1)
    if epe.reason:
        return epe
    return Figure(f"{epe.text} / {bad.cell()}", interval=epe.interval)


def _robustness_model(ctx: Context, entry: Entry) -> dict[str, Any] | Figure:
    """``entry``'s model in the robustness document, or the NOT TESTED figure saying why not."""
    if ctx.robustness is None:
        return untested("no dicc robustness JSON named (--robustness-json FILE)")
    found = next((m for m in ctx.robustness["models"] if m["spec"] == entry.spec), None)
    if found is None:
        return untested(f"not in {ctx.plan.config.robustness}")
    return found


def _fields(entry: dict[str, Any]) -> Interval:
    """An mCE entry's or a cell's interval fields (NaN where the JSON holds null)."""
    return Interval(*(math.nan if entry[k] is None else entry[k]
                      for k in ("estimate", "low", "high", "frames")))


def _mce(ctx: Context, entry: Entry) -> Figure:
    model = _robustness_model(ctx, entry)
    if isinstance(model, Figure):
        return model
    reference = ctx.robustness["config"].get("reference", "none")
    mine = [e for e in ctx.robustness.get("mce", [])
            if e["model"] == entry.spec and e["metric"] == "mce_epe"]
    if not mine:
        return untested("the sweep's reference (mCE is against it)" if model.get("reference")
                        else "the sweep ran no corruptions against a reference"
                        if reference == "none" or not ctx.robustness["config"].get("corruptions")
                        else "no mCE: a corruption cell failed or did not run")
    texts = [f"{e['views']} {_fields(e).text(2)}" for e in mine if math.isfinite(
        _fields(e).estimate)]
    if not texts:
        return untested(mine[0].get("reason") or "no finite value")
    partial = f" ({mine[0]['reason']})" if mine[0].get("reason") else ""  # of the common ones
    return Figure(f"vs {reference}: " + ", ".join(texts) + partial, interval=_fields(mine[0]))


def _attacks(ctx: Context, entry: Entry) -> Figure:
    model = _robustness_model(ctx, entry)
    if isinstance(model, Figure):
        return model
    cells = [c for c in ctx.robustness["cells"] if c["model"] == entry.spec
             and c["kind"] == "attack"]
    done = [c for c in cells if c["status"] == "ok" and c.get("intervals")]
    if not done:
        return untested("no attack cell in the sweep" if not cells else
                        "not attackable by gradient" if model.get("attackable") is False
                        else f"its attack cells did not finish ({cells[0].get('reason', '')})")
    top = max(c["eps_255"] for c in done)
    views = "both" if any(c["views"] == "both" for c in done if c["eps_255"] == top) \
        else next(c["views"] for c in done if c["eps_255"] == top)
    chosen = [c for c in done if c["eps_255"] == top and c["views"] == views]
    values = [(c["attack"], _fields(c["intervals"]["all"]["epe"])) for c in chosen]
    return Figure(f"eps {top:g}/255, {views}: " + ", ".join(
        f"{name} {value.text(2)}" for name, value in values), interval=values[0][1])


@dataclass(frozen=True)
class Column:
    """One column: its heading, its figure for a model, the sentence saying what it
    measures (from the plan: frames, sizes, seeds), and whether a clock measured it
    (``timed``: stored under the row's ``runtime``, as the scores keep their timings)."""

    heading: str
    figure: Callable[[Context, Entry], Figure]
    describe: Callable[[Plan], str]
    timed: bool = False


COLUMNS: tuple[Column, ...] = (
    Column("parameters", _parameters, lambda plan: "Learnable parameters (0 for a classical "
           "method)."),
    Column("GFLOPs 384x1280", _gflops, lambda plan: (
        f"GFLOPs of one forward at {flops.SIZE[0]}x{flops.SIZE[1]} px searching "
        f"{flops.MAX_DISP} px (a network with a fixed range keeps its own), counted by "
        "PyTorch's flop counter: 2 per multiply-add, nothing for elementwise work.")),
    Column("latency (ms/frame)", _latency, lambda plan: (
        f"Warm milliseconds per frame on the protocol test set's frames "
        f"({plan.base.height}x{plan.base.width} px when generated) on "
        f"{plan.available[0].loaded.device if plan.available else 'the device'} "
        "(section 6's measurement; timings on a busy machine are indicative only)."),
        timed=True),
    Column("RDS EPE (px)", _rds("epe", 2), lambda plan: (
        f"End-point error on {plan.reference.note}, pooled over its pixels (section 1's "
        "cells; name held-out data of other statistics than training with --rds FILE).")),
    Column("RDS bad-3 (%)", _rds("bad_3", 1), lambda plan: (
        "Percent of those pixels off by more than 3 px.")),
    Column("suite bad-3 (%)", lambda ctx, e: ctx.figures[e.spec]["accuracy"], lambda plan: (
        f"The matching suite's accuracy: bad-3 on {frame_options(plan.config).describe()}, "
        "on the pixels that are neither holes nor occluded.")),
    Column("anti-correlated: bad-3 rise", lambda ctx, e: ctx.figures[e.spec]["anticorrelated"],
           lambda plan: ("Points of bad-3 gained when the right view is contrast-reversed "
                         "(nothing matches it): large for a matcher, near 0 for a network "
                         "that ignores the right view; a paired interval over the frames.")),
    Column("unrelated view: bad-3 rise", lambda ctx, e: ctx.figures[e.spec]["uncorrelated"],
           lambda plan: "The same with the right view of another frame."),
    Column("right view replaced: change (px)",
           lambda ctx, e: ctx.figures[e.spec]["binocular"],
           lambda plan: ("Mean |change| of the disparity when the right view is replaced by "
                         "an unrelated one (0 for a network that never reads it).")),
    Column("invariance (cost layer)", _invariance, lambda plan: (
        "The invariance suite's verdicts on an exposed matching cost (permutation, chunked, "
        f"locality, shift, forward_cost; {plan.config.invariance_examples} hypothesis "
        f"example(s) a property, --stereo-seed {plan.config.seed}).")),
    Column("monocular reliance", _reliance, lambda plan: (
        "Section 4c's index b / (|a| + |b|) on cue-conflict frames: 0 matches the views, 1 "
        "reads depth from the left picture.")),
    Column("Motorcycle EPE / bad-3", _motorcycle, lambda plan: (
        "EPE (px) / bad-3 (%) on the Middlebury Motorcycle pair at 1/"
        f"{plan.config.real_scale} size (one pair: no interval).")),
    Column("mCE (EPE)", _mce, lambda plan: (
        f"From {plan.config.robustness or 'a dicc robustness JSON (none named)'}: the "
        "mean corruption error of the EPE against the sweep's reference, per views.")),
    Column("attacks: EPE", _attacks, lambda plan: (
        "From the same JSON: EPE under each gradient attack at its largest budget, both "
        "views where run.")),
)


# ---------------------------------------------------------------------------- the section


def read_robustness(path: str | None) -> dict[str, Any] | None:
    """The ``dicc robustness`` document at ``path`` (None for None); UsageError naming the
    file when it cannot be read or is no such document."""
    if path is None:
        return None
    try:
        document = json.loads(Path(path).expanduser().read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"--robustness-json {path}: cannot read it ({err}); name the "
                         "robustness.json that dicc robustness wrote") from None
    if not (isinstance(document, dict)
            and str(document.get("format", "")).startswith(ROBUSTNESS_FORMAT)
            and all(k in document for k in ("models", "cells", "config"))):
        raise UsageError(f"--robustness-json {path}: not a dicc robustness result (no format "
                         f"{ROBUSTNESS_FORMAT}N with models and cells); name its robustness.json")
    return document


def frame_options(config: ReportConfig) -> FrameOptions:
    """The matching suite's frames of the verdict: its default size and range, the report's
    seed, ``verdict_frames`` frames."""
    return FrameOptions(config.seed, config.verdict_frames)


def measures(plan: Plan) -> list[Measure]:
    """The protocol test set and the Motorcycle pair, whose cells the table reads (scored
    once, by the sections that declare them first); none when the section is left out."""
    if not plan.config.verdict_frames:
        return []
    return [Measure(plan.reference, plan.config.frames),
            *(Measure(d, plan.config.domain_frames) for d in plan.real if d.key == MOTORCYCLE)]


def rows(plan: Plan, scorer: Scorer) -> dict[str, dict[str, Figure]]:
    """Every available model's figures by column heading; stored with the scores."""
    options = frame_options(plan.config)
    ctx = Context(plan, scorer, make_frames(options), read_robustness(plan.config.robustness))
    found = {}
    for entry in plan.available:
        try:
            disps = matching_outputs(entry, ctx.frames, options)
        except ModelError as err:
            scorer.failed(entry, err)
            disps = f"its code failed: {err}"
        ctx.figures[entry.spec] = matching_figures(disps, ctx.frames)
        found[entry.spec] = {c.heading: c.figure(ctx, entry) for c in COLUMNS}
        scorer.scores[(entry.spec, KEY)] = {"model_spec": entry.spec, "domain_key": KEY, **{
            part: {c.heading: found[entry.spec][c.heading].as_dict() for c in COLUMNS
                   if c.timed == (part == "runtime")} for part in ("figures", "runtime")},
            # A model whose code failed: its row is marked, as every cell of it.
            **({"failed": str(entry.failure)} if entry.failure is not None else {})}
    return found


def table_section(plan: Plan, scores: dict[tuple[str, str], dict[str, Any]]) -> Section:
    """The section from the stored rows (:func:`rows`): the columns' sentences and the table."""
    section = Section(TITLE)
    if not plan.config.verdict_frames:
        return section.add(Paragraph("Left out (--verdict-frames 0)."))
    section.add(Paragraph(
        "Per model every figure the report has on whether it matches the two views or reads "
        "depth from one picture; aggregates carry their 95 % bootstrap interval over frames "
        "(value [low, high]). A figure that could not be measured says NOT TESTED and why. "
        "The table states numbers; which network matches is read from them."))
    section.add(Paragraph(" ".join(f"**{c.heading}**: {c.describe(plan)}" for c in COLUMNS)))
    body, failures = [], []
    for entry in plan.available:
        row = scores.get((entry.spec, KEY)) or {}
        if row.get("failed"):  # its code failed: said once, under the table, not per cell
            failures.append(f"{entry.shown}: its code failed: {row['failed']}.")
            body.append([entry.shown, *(["failed"] * len(COLUMNS))])
            continue
        stored = {**row.get("figures", {}), **row.get("runtime", {})}
        body.append([entry.shown, *(Figure.from_dict(stored[c.heading]).cell() if c.heading
                                    in stored else f"{NOT_TESTED}: not measured"
                                    for c in COLUMNS)])
    section.add(Table(["model", *(c.heading for c in COLUMNS)], body,
                      caption="The verdict: which networks match"))
    return section.add(Paragraph(" ".join(failures))) if failures else section


def render(plan: Plan, scorer: Scorer) -> Section:
    """Measure the rows, store them, and render them."""
    if plan.config.verdict_frames:
        rows(plan, scorer)
    return table_section(plan, scorer.scores)


def command(config: ReportConfig) -> str:
    """A ``dicc report`` command that reproduces the verdict's numbers: the models and every
    setting they depend on."""
    words = ["dicc", "report", "--models", *config.models] if config.models else ["dicc", "report"]
    for flag, value in (("--rds", config.rds), ("--frames", config.frames),
                        ("--seed", config.seed), ("--verdict-frames", config.verdict_frames),
                        ("--invariance-examples", config.invariance_examples),
                        ("--cue-frames", config.cue_frames), ("--height", config.height),
                        ("--width", config.width), ("--real-scale", config.real_scale),
                        ("--robustness-json", config.robustness), ("--device", config.device)):
        if value is not None:
            words += [flag, str(value)]
    words += [word for label in config.labels for word in ("--model-label", label)]
    words += ["--quick"] if config.quick else []
    words += ["--no-motorcycle"] if not config.motorcycle else []
    words += ["--allow-untrained"] if config.allow_untrained else []
    words += ["--gflops" if config.gflops else "--no-gflops"]
    return shlex.join(words)


def markdown(plan: Plan, scores: dict[tuple[str, str], dict[str, Any]]) -> str:
    """The section as Markdown for docs/results.md, headed by the command that made it."""
    section = table_section(plan, scores)
    reproduce = Paragraph(f"Reproduce with `{command(plan.config)}`.")
    return to_markdown(Document(section.title, [reproduce, *section.blocks], []))


SECTION = ReportSection("verdict", measures, render)
