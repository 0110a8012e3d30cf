"""benchmarks/robustness_summary.py: headline tables from dicc robustness JSON files."""

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[2] / "benchmarks" / "robustness_summary.py"
spec = importlib.util.spec_from_file_location("robustness_summary", SCRIPT)
summary = importlib.util.module_from_spec(spec)
spec.loader.exec_module(summary)


def interval(value, frames=4):
    return {"estimate": value, "low": value - 0.1, "high": value + 0.1, "frames": frames}


def cell(model, kind, epes, views=None, status="ok", **fields):
    frames = [{"metrics": {"all": {"epe": e}}, "stability": 2 * e} for e in epes]
    return {"model": model, "kind": kind, "views": views, "status": status,
            "corruption": fields.get("corruption"), "attack": fields.get("attack"),
            "eps_255": fields.get("eps_255"), "per_image": frames, "reason": "",
            "intervals": {"all": {"epe": interval(sum(epes) / len(epes)),
                                  "bad_3": interval(5.0)}}}


def document():
    return {"config": {"models": ["net"]}, "mce": [
        {"model": "net", "views": "both", "metric": "mce_epe", **interval(0.8)}],
        "cells": [cell("net", "clean", [1.0, 1.0]),
                  cell("net", "corruption", [2.0, 4.0], "both", corruption="fog"),
                  cell("net", "corruption", [4.0, 6.0], "both", corruption="snow"),
                  cell("net", "attack", [9.0, 9.0], "both", attack="pgd", eps_255=8.0),
                  cell("net", "corruption", [1.0, 1.0], "left", status="failed",
                       corruption="fog")]}


def test_corruptions_are_averaged_frame_by_frame_then_over_frames():
    found = summary.frame_average(document()["cells"][1:3], "epe")
    assert found.estimate == pytest.approx(4.0)  # frames 3 and 5, then their mean
    assert found.frames == 2


def test_a_row_per_model_with_every_figure_and_the_cells_without_values(tmp_path, capsys):
    path = tmp_path / "robustness.json"
    path.write_text(json.dumps(document()))
    assert summary.main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "| net | 1.00 [0.90, 1.10] |" in out
    assert "| model | pgd 8/255, both |" in out and "9.00" in out
    assert "0.80 [0.70, 0.90]" in out  # mCE, both
    assert "net, corruption fog on left: failed" in out
    row = summary.model_rows(document(), "net")
    assert row["corrupted EPE, left"] == "–" and row["mCE, left"] == "–"


def test_an_unreadable_file_is_one_line_and_exit_2(tmp_path, capsys):
    assert summary.main([str(tmp_path / "missing.json")]) == 2
    assert "cannot read" in capsys.readouterr().err
