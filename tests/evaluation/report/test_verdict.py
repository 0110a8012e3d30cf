"""The report's verdict section: a row per model with its figures and their intervals over
frames, NOT TESTED with the reason where a figure cannot be measured (no exposed cost, a model
missing from the robustness JSON, the Motorcycle pair left out), a left-only network that
neither collapses nor changes when the right view is replaced, the robustness JSON's mCE and
attacks, the invariance suite's cost-layer verdicts, and the Markdown with its command."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from dicc.cli import main
from dicc.evaluation.report import reliance, verdict, verdict_figures
from dicc.evaluation.report import run as report_run
from dicc.evaluation.report.models import build_entries
from dicc.evaluation.report.render import Table
from dicc.evaluation.report.run import ReportConfig, Scorer, make_plan
from dicc.evaluation.robustness.sweep import RobustnessConfig, run_robustness
from dicc.evaluation.suites.certificate import PASS
from dicc.evaluation.suites.pytest_plugin import INVARIANCE, LEFT_ONLY
from dicc.evaluation.suites.suite_frames import FrameOptions, make_frames

MODELS = ("ssd", "sgbm", LEFT_ONLY)


@pytest.fixture(scope="module")
def sweep(rds_h5, tmp_path_factory) -> str:
    """A dicc robustness JSON of SSD and SGBM (not the left-only net): one corruption
    against SGBM, FGSM on both views, 3 frames."""
    out = tmp_path_factory.mktemp("sweep")
    run_robustness(RobustnessConfig(
        models=("ssd", "sgbm"), data=str(rds_h5), corruptions=("gaussian_noise",),
        severities=(1,), views=("both",), attacks=("fgsm",), eps=(4.0,), steps=1,
        reference="sgbm", out=str(out), device="cpu", threads=1))
    return str(out / "robustness.json")


@pytest.fixture(scope="module")
def rendered(sweep, tmp_path_factory):
    """The section for MODELS on 5 RDS frames of 64x128 px, 5 matching-suite frames and 5
    cue-conflict frames, without an invariance run."""
    root = tmp_path_factory.mktemp("verdict")
    config = ReportConfig.preset(False, models=MODELS, motorcycle=False, frames=5, height=64,
                                 width=128, cue_frames=5, verdict_frames=5,
                                 invariance_examples=0, robustness=sweep, seed=3)
    plan = make_plan(config, build_entries(list(MODELS), torch.device("cpu")))
    scorer = Scorer(root / "cache", root / "results", False, 0, lambda line: None)
    for entry in plan.available:
        for measure in verdict.measures(plan):
            scorer.measure(entry, measure)
    reliance.render(plan, scorer)
    section = verdict.render(plan, scorer)
    scorer.close()
    table = next(block for block in section.blocks if isinstance(block, Table))
    return plan, scorer, section, {row[0]: dict(zip(table.columns, row, strict=True))
                                   for row in table.rows}


def _figure(scorer, spec: str, column: str) -> verdict_figures.Figure:
    row = scorer.scores[(spec, verdict.KEY)]
    return verdict_figures.Figure.from_dict({**row["figures"], **row["runtime"]}[column])


def test_one_row_per_model_with_every_column_and_intervals(rendered):
    plan, scorer, section, rows = rendered
    assert list(rows) == list(MODELS)
    assert verdict.SECTION in report_run.SECTIONS and section.title == verdict.TITLE
    assert all(len(row) == 1 + len(verdict.COLUMNS) for row in rows.values())
    for column in ("RDS EPE (px)", "RDS bad-3 (%)", "suite bad-3 (%)", "latency (ms/frame)",
                   "right view replaced: change (px)"):
        figure = _figure(scorer, "ssd", column)
        assert figure.interval is not None and figure.interval.frames == 5, column
        assert "[" in rows["ssd"][column] and figure.interval.low <= figure.interval.high
    assert _figure(scorer, "sgbm", "monocular reliance").interval.frames == 5
    assert list(scorer.scores[("ssd", verdict.KEY)]["runtime"]) == ["latency (ms/frame)"]
    # Every column is described in a sentence of its own.
    described = " ".join(b.text for b in section.blocks if hasattr(b, "text"))
    assert all(f"**{column.heading}**:" in described for column in verdict.COLUMNS)


def test_what_cannot_be_measured_is_not_tested_with_the_reason(rendered):
    _, _, _, rows = rendered
    assert rows["sgbm"]["invariance (cost layer)"].startswith(
        "NOT TESTED: exposes no features()/matching_cost()")
    assert rows["ssd"]["invariance (cost layer)"] == \
        "NOT TESTED: left out (--invariance-examples 0)"
    assert rows[LEFT_ONLY]["mCE (EPE)"].startswith("NOT TESTED: not in ")
    assert rows[LEFT_ONLY]["attacks: EPE"].startswith("NOT TESTED: not in ")
    assert rows["sgbm"]["mCE (EPE)"] == "NOT TESTED: the sweep's reference (mCE is against it)"
    assert rows["sgbm"]["attacks: EPE"] == "NOT TESTED: not attackable by gradient"
    assert all(row["Motorcycle EPE / bad-3"] == "NOT TESTED: left out (--no-motorcycle)"
               for row in rows.values())
    assert rows["sgbm"]["GFLOPs 384x1280"].startswith("NOT TESTED: no convolution")


def test_the_robustness_columns_are_the_json_s_numbers(rendered, sweep):
    _, scorer, _, rows = rendered
    document = json.loads(open(sweep).read())
    mce = next(e for e in document["mce"] if e["model"] == "ssd" and e["metric"] == "mce_epe")
    assert rows["ssd"]["mCE (EPE)"].startswith(f"vs sgbm: both {mce['estimate']:.2f} [")
    attack = next(c for c in document["cells"] if c["model"] == "ssd" and c["kind"] == "attack")
    epe = attack["intervals"]["all"]["epe"]["estimate"]
    assert rows["ssd"]["attacks: EPE"].startswith(f"eps 4/255, both: fgsm {epe:.2f}")


def test_a_left_only_network_neither_collapses_nor_follows_the_right_view(rendered):
    _, scorer, _, rows = rendered
    change = _figure(scorer, LEFT_ONLY, "right view replaced: change (px)").interval
    assert change.estimate == 0 and change.high == 0
    for column in ("anti-correlated: bad-3 rise", "unrelated view: bad-3 rise"):
        rise = _figure(scorer, LEFT_ONLY, column).interval
        assert rise.low <= 0 <= rise.high and abs(rise.estimate) < 0.5, column
        # The matcher on the same frames: its accuracy collapses when nothing matches.
        assert _figure(scorer, "ssd", column).interval.low > 20, column
    assert _figure(scorer, "ssd", "right view replaced: change (px)").interval.low > 1


def test_the_markdown_carries_the_table_and_the_command(rendered):
    plan, scorer, _, _ = rendered
    text = verdict.markdown(plan, scorer.scores)
    assert text.startswith(f"# {verdict.TITLE}\n")
    assert "dicc report --models ssd sgbm dicc.evaluation.suites.controls:make_left_only" in text
    assert f"--robustness-json {plan.config.robustness}" in text and "--seed 3" in text
    assert "| model | parameters | GFLOPs 384x1280 |" in text
    assert text.count("\n| ") == 2 + len(MODELS) and "--gflops" in text


def test_the_quick_report_leaves_the_flops_out(rendered):
    plan, scorer, _, _ = rendered
    quick = dataclasses.replace(plan, config=dataclasses.replace(plan.config, gflops=False))
    ctx = verdict_figures.Context(quick, scorer, [], None)
    assert not ReportConfig.preset(True).gflops
    assert verdict.COLUMNS[1].figure(ctx, plan.available[0]).reason.startswith("left out")


def test_the_cost_layer_verdicts_come_from_the_invariance_suite():
    config = ReportConfig.preset(True, invariance_examples=1, seed=3)
    found = verdict_figures.invariance_verdicts("ssd", config)
    assert [v.property for v in found] == list(INVARIANCE.properties)
    assert all(v.verdict == PASS for v in found)
    assert verdict_figures.invariance_figure(found).text == \
        f"PASS: {', '.join(INVARIANCE.properties)}"
    assert verdict_figures.invariance_figure("no run").reason == "no run"


def test_matching_figures_need_frames_the_network_can_take():
    frames = make_frames(FrameOptions(seed=1, frames=5))
    figures = verdict_figures.matching_figures("cannot run on 64x128 frames: too small", frames)
    assert {f.reason for f in figures.values()} == {"cannot run on 64x128 frames: too small"}


def test_bad_verdict_options_are_one_line_and_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.json"
    junk.write_text("[1, 2]")
    for argv, word in ((["--verdict-frames", "3"], "--verdict-frames 3"),
                       (["--robustness-json", str(junk)], "not a dicc robustness result"),
                       (["--robustness-json", str(tmp_path / "none.json")], "cannot read")):
        assert main(["report", "--quick", "--models", "ssd", "--out", str(tmp_path / "r"),
                     *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("dicc report: error:") and len(err.splitlines()) == 1
        assert word in err
