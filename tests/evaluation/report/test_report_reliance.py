"""The report's "Monocular reliance" section: each model's index on cue-conflict frames
beside its RDS bad-3 (SGBM near 0, the monocular control above 0.5), a scatter of the two,
the indices in the scores, a model that cannot run named with its reason, and the section
declared like any other (its RDS scores shared with the RDS tables)."""

from __future__ import annotations

import math

import pytest
import torch

from dicc.errors import UsageError
from dicc.evaluation.report import reliance
from dicc.evaluation.report import run as report_run
from dicc.evaluation.report.models import build_entries
from dicc.evaluation.report.render import Paragraph, Picture, Table
from dicc.evaluation.report.run import ReportConfig, Scorer, declared, make_plan
from dicc.evaluation.robustness import cue

MONOCULAR = "dicc.evaluation.suites.monocular:make_monocular"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """The section for SGBM and the monocular control on 8 cue frames of 96 x 192 px."""
    root = tmp_path_factory.mktemp("reliance")
    config = ReportConfig.preset(False, motorcycle=False, frames=1, height=96, width=192,
                                 cue_frames=8, seed=3)
    plan = make_plan(config, build_entries(["sgbm", MONOCULAR], torch.device("cpu")))
    scorer = Scorer(root / "cache", root / "results", False, 0, lambda line: None)
    for entry in plan.available:
        for measure in reliance.measures(plan):
            scorer.measure(entry, measure)
    section = reliance.render(plan, scorer)
    scorer.close()
    return plan, scorer, section


def test_the_table_gives_each_index_beside_its_rds_accuracy(rendered):
    plan, scorer, section = rendered
    table = next(block for block in section.blocks if isinstance(block, Table))
    assert table.columns == ["model", "monocular-reliance index", "RDS bad-3 (%)"]
    rows = {row[0]: row for row in table.rows}
    matcher, control = (scorer.scores[(spec, reliance.KEY)] for spec in ("sgbm", MONOCULAR))
    index = matcher["intervals"]["all"][cue.METRIC]
    assert abs(index["estimate"]) < 0.1 and index["frames"] == 8
    assert control["intervals"]["all"][cue.METRIC]["low"] > 0.5
    assert rows["sgbm"][1].startswith(f"{index['estimate']:.2f} [")
    assert rows["sgbm"][2] != "–" and len(matcher["per_image"]) == 8
    assert any(isinstance(block, Picture) and block.name == "reliance-scatter"
               and block.png.startswith(b"\x89PNG") for block in section.blocks)


def test_a_model_that_cannot_take_the_frames_says_why(rendered, monkeypatch):
    plan, scorer, _ = rendered

    def refuse(loaded, frames, clock=None):
        raise UsageError("frames of 96x192 px are too small for it")

    monkeypatch.setattr(cue, "reliance_cell", refuse)
    table = next(b for b in reliance.render(plan, scorer).blocks if isinstance(b, Table))
    assert table.rows[0][1] == "not tested: cannot run: frames of 96x192 px are too small for it"
    assert scorer.scores[("sgbm", reliance.KEY)]["status"] == cue.NOT_TESTED


def test_the_section_is_declared_and_left_out_without_frames():
    config = ReportConfig.preset(True, motorcycle=False)
    plan = make_plan(config, build_entries(["ssd"], torch.device("cpu")))
    assert reliance.SECTION in report_run.SECTIONS
    assert declared(plan)[reliance.SECTION.name] == []  # the RDS tables score its frames
    assert reliance.cue_domain(plan).params.texture == "cue"
    empty = make_plan(ReportConfig.preset(True, motorcycle=False, cue_frames=0), plan.entries)
    assert reliance.measures(empty) == []
    blocks = reliance.render(empty, None).blocks
    assert isinstance(blocks[0], Paragraph) and "--cue-frames 0" in blocks[0].text


def test_an_index_stored_as_null_reads_back_as_no_value():
    # write_json stores a NaN index (a fit that found no finite pixel) as nulls
    row = {"intervals": {"all": {cue.METRIC: {"estimate": None, "low": None, "high": None,
                                              "frames": 0}}}}
    assert math.isnan(reliance.index_of(row).estimate)
    assert reliance.index_of(row).text() == reliance.index_of({}).text()
