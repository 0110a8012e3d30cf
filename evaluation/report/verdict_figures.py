"""The figures of ``dicc report``'s verdict (:mod:`dicc.evaluation.report.verdict`, which
sets them in its table): what each cell measures of a model, as a :class:`Figure` (a value
with its 95 % interval over frames where it is an aggregate, or NOT TESTED with the reason).

It reuses what the report scores: the protocol test set's accuracy and warm runtime (the RDS
tables' cells), the monocular-reliance index of section 4c, the Motorcycle cell. It measures
at render time, as section 4c does: the matching suite's figures on the suite's random-dot
frames drawn from the report's seed (:mod:`dicc.evaluation.suites.matching_figures`), the
invariance suite's cost-layer verdicts (a pytest run of
:mod:`dicc.evaluation.suites.invariance_suite` on the model, its verdicts read back as
:class:`dicc.evaluation.suites.certificate.Verdict`), the FLOPs of one forward at 384x1280
(:mod:`dicc.evaluation.scoring.flops`, cached in the frame cache). It reads mCE and the
attacks' EPE from a ``dicc robustness`` JSON (:func:`read_robustness`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from torch import Tensor

from dicc.errors import ModelError, UsageError
from dicc.evaluation.report import reliance as report_reliance
from dicc.evaluation.report.cells import interval, runtime
from dicc.evaluation.report.models import Entry
from dicc.evaluation.scoring import flops
from dicc.evaluation.scoring.statistics import NO_VALUE, Interval, compare
from dicc.evaluation.suites.certificate import FAIL, NOT_TESTED, PASS, Verdict
from dicc.evaluation.suites.matching_figures import (
    bad3,
    by_condition,
    condition_pairs,
    frame_bad3,
    mean_change,
)
from dicc.evaluation.suites.model_process import Hosted, predict
from dicc.evaluation.suites.suite_frames import Frame, FrameOptions
from dicc.models.stereo import round_max_disp

if TYPE_CHECKING:
    from dicc.evaluation.report.run import Plan, ReportConfig, Scorer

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


# ---------------------------------------------------------------------------- the columns' figures


def parameters(ctx: Context, entry: Entry) -> Figure:
    """The model's learnable parameters (a count; 0 for a classical method)."""
    return Figure(f"{entry.parameters:,}")


def gflops(ctx: Context, entry: Entry) -> Figure:
    """GFLOPs (1e9 FLOPs) of one forward at :data:`flops.SIZE`, cached by the network's
    config; NOT TESTED where torch runs none of its work or it is left out."""
    if not entry.loaded.is_torch:
        return untested("runs no torch operators to count (an ONNX graph)")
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


def latency(ctx: Context, entry: Entry) -> Figure:
    """Warm milliseconds per frame on the protocol test set, with its interval."""
    score = ctx.score(entry, ctx.plan.reference.key)
    if not score or score.get("failed") or "runtime" not in score:
        return untested((score or {}).get("failed") or "not scored")
    return measured(runtime(score), 1)


def rds(metric: str, digits: int) -> Callable[[Context, Entry], Figure]:
    """The column of the protocol test set's pooled ``metric`` (``digits`` decimals)."""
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


def invariance(ctx: Context, entry: Entry) -> Figure:
    """The invariance suite's cost-layer verdicts (:func:`invariance_figure`)."""
    if not entry.loaded.capabilities.matching_cost:
        return untested("exposes no features()/matching_cost(): the cost layer does not apply")
    if not ctx.plan.config.invariance_examples:
        return untested("left out (--invariance-examples 0)")
    return invariance_figure(invariance_verdicts(entry.spec, ctx.plan.config))


def reliance(ctx: Context, entry: Entry) -> Figure:
    """Section 4c's monocular-reliance index b / (|a| + |b|), with its interval."""
    if not ctx.plan.config.cue_frames:
        return untested("left out (--cue-frames 0)")
    row = ctx.score(entry, report_reliance.KEY) or {}
    why = row.get("failed") or row.get("reason")
    if why:
        return untested(why)
    return measured(report_reliance.index_of(row))


def motorcycle(ctx: Context, entry: Entry) -> Figure:
    """EPE (px) / bad-3 (%) on the Motorcycle pair (its interval: the EPE's)."""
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


def mce(ctx: Context, entry: Entry) -> Figure:
    """The robustness JSON's mCE of the EPE against its reference, per views."""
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
    values = [(e["views"], Interval.from_json(e) or NO_VALUE) for e in mine]
    texts = [f"{views} {value.text(2)}" for views, value in values
             if math.isfinite(value.estimate)]
    if not texts:
        return untested(mine[0].get("reason") or "no finite value")
    partial = f" ({mine[0]['reason']})" if mine[0].get("reason") else ""  # of the common ones
    return Figure(f"vs {reference}: " + ", ".join(texts) + partial, interval=values[0][1])


def attacks(ctx: Context, entry: Entry) -> Figure:
    """The robustness JSON's EPE under each attack at its largest budget (both views
    where run)."""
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
    values = [(c["attack"], Interval.from_json(c["intervals"]["all"]["epe"]) or NO_VALUE)
              for c in chosen]
    return Figure(f"eps {top:g}/255, {views}: " + ", ".join(
        f"{name} {value.text(2)}" for name, value in values), interval=values[0][1])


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

