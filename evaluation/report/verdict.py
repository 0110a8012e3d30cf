"""Section "The verdict: which networks match" of ``dicc report``: one row per model with
every figure the project has on whether a network matches the views or reads depth from one
picture, each with its 95 % interval over frames where it is an aggregate, and a sentence per
column saying what it measures. It states numbers; it ranks nothing.

This module is the table: its columns, its rows, their rendering. What each cell measures
(the report's cells it reuses, the matching and invariance suites run at render time, the
FLOPs, a ``dicc robustness`` JSON's mCE and attacks) is
:mod:`dicc.evaluation.report.verdict_figures`. A figure that could not be measured is NOT
TESTED with the reason. The rows are stored with the scores (key :data:`KEY`);
:func:`markdown` writes the table with the command that reproduces it (``OUT/verdict.md``,
for docs/results.md).
"""

from __future__ import annotations

import shlex
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dicc.errors import ModelError
from dicc.evaluation.report.measures import Measure, ReportSection
from dicc.evaluation.report.models import Entry
from dicc.evaluation.report.render import Document, Paragraph, Section, Table, to_markdown
from dicc.evaluation.report.verdict_figures import (
    MOTORCYCLE,
    Context,
    Figure,
    attacks,
    frame_options,
    gflops,
    invariance,
    latency,
    matching_figures,
    matching_outputs,
    mce,
    motorcycle,
    parameters,
    rds,
    read_robustness,
    reliance,
)
from dicc.evaluation.scoring import flops
from dicc.evaluation.suites.certificate import NOT_TESTED
from dicc.evaluation.suites.suite_frames import make_frames

if TYPE_CHECKING:
    from dicc.evaluation.report.run import Plan, ReportConfig, Scorer

KEY = "verdict"  # the scores' key of a model's verdict row
FILE = "verdict.md"
TITLE = "7. The verdict: which networks match"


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
    Column("parameters", parameters, lambda plan: "Learnable parameters (0 for a classical "
           "method)."),
    Column("GFLOPs 384x1280", gflops, lambda plan: (
        f"GFLOPs of one forward at {flops.SIZE[0]}x{flops.SIZE[1]} px searching "
        f"{flops.MAX_DISP} px (a network with a fixed range keeps its own), counted by "
        "PyTorch's flop counter: 2 per multiply-add, nothing for elementwise work.")),
    Column("latency (ms/frame)", latency, lambda plan: (
        f"Warm milliseconds per frame on the protocol test set's frames "
        f"({plan.base.height}x{plan.base.width} px when generated) on "
        f"{plan.available[0].loaded.device if plan.available else 'the device'} "
        "(section 6's measurement; timings on a busy machine are indicative only)."),
        timed=True),
    Column("RDS EPE (px)", rds("epe", 2), lambda plan: (
        f"End-point error on {plan.reference.note}, pooled over its pixels (section 1's "
        "cells; name held-out data of other statistics than training with --rds FILE).")),
    Column("RDS bad-3 (%)", rds("bad_3", 1), lambda plan: (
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
    Column("invariance (cost layer)", invariance, lambda plan: (
        "The invariance suite's verdicts on an exposed matching cost (permutation, chunked, "
        f"locality, shift, forward_cost; {plan.config.invariance_examples} hypothesis "
        f"example(s) a property, --stereo-seed {plan.config.seed}).")),
    Column("monocular reliance", reliance, lambda plan: (
        "Section 4c's index b / (|a| + |b|) on cue-conflict frames: 0 matches the views, 1 "
        "reads depth from the left picture.")),
    Column("Motorcycle EPE / bad-3", motorcycle, lambda plan: (
        "EPE (px) / bad-3 (%) on the Middlebury Motorcycle pair at 1/"
        f"{plan.config.real_scale} size (one pair: no interval).")),
    Column("mCE (EPE)", mce, lambda plan: (
        f"From {plan.config.robustness or 'a dicc robustness JSON (none named)'}: the "
        "mean corruption error of the EPE against the sweep's reference, per views.")),
    Column("attacks: EPE", attacks, lambda plan: (
        "From the same JSON: EPE under each gradient attack at its largest budget, both "
        "views where run.")),
)


# ---------------------------------------------------------------------------- the section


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
