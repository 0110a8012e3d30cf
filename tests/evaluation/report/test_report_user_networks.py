"""``dicc report`` with users' networks (issue 35): a network that ignores a view, one whose
forward raises, one whose factory raises and a checkpoint of a trained user network beside a
project model. A failed model costs the report only its own cells (exit 1, its first error
printed); the title is neutral, the project's targets judge only the project's models,
``--trained-on`` takes a documented domain key, and the Models table says where each user
network's weights come from."""

from __future__ import annotations

import contextlib
import io
import json
import re
import sys
from pathlib import Path

import pytest
import torch

from dicc.cli import main
from dicc.evaluation.report.verdict import KEY as VERDICT
from dicc.hub.checkpoint import Factory, save_checkpoint
from rdsgen import RDSParams

MODULE = "ur35"
# The networks of tests/failing_networks.py, with a declared range.
SOURCE = ((Path(__file__).resolve().parents[2] / "failing_networks.py").read_text()
          + "\n\nLeftOnly.max_disp = 16\n")
TINY = RDSParams(height=64, width=96, max_disp=12.0, min_disp=2.0, max_objects=2)
LEFT, RAISES, BROKEN = (f"{MODULE}:{name}" for name in ("left_only", "raises", "broken"))


@pytest.fixture(scope="module")
def user_module(tmp_path_factory):
    root = tmp_path_factory.mktemp("users")
    (root / f"{MODULE}.py").write_text(SOURCE)
    sys.path.insert(0, str(root))
    yield root
    sys.path.remove(str(root))
    sys.modules.pop(MODULE, None)


@pytest.fixture(scope="module")
def report(user_module):
    """A quick report of the three user networks, a trained checkpoint of the left-only one
    (trained on RDS by its sidecar) and SSD, as ``dicc report`` runs it."""
    torch.manual_seed(0)
    network = __import__(MODULE).left_only()
    trained = user_module / "trained"
    save_checkpoint(network, trained, factory=Factory(LEFT, 16),
                    dataset={"name": "rds", "params": TINY.to_dict()})
    out = user_module / "out"
    argv = ["report", "--quick", "--out", str(out), "--cache", str(user_module / "cache"),
            "--models", LEFT, RAISES, BROKEN, str(trained), "ssd",
            "--trained-on", f"{LEFT}=rds (64x96 frames, by hand)", "--no-motorcycle",
            "--frames", "1", "--threads", "1", "--device", "cpu"]
    return {"argv": argv, "out": out, "trained": str(trained)}


@pytest.fixture(scope="module")
def ran(report):
    stderr = io.StringIO()  # module scope: capsys is per test
    with contextlib.redirect_stderr(stderr):
        code = main(report["argv"])
    return {**report, "code": code, "stderr": stderr.getvalue().splitlines(),
            "json": json.loads((report["out"] / "report.json").read_text()),
            "markdown": (report["out"] / "report.md").read_text()}


def _scores(ran, spec: str) -> list[dict]:
    """The scored cells of model `spec` (not its row of the verdict, which scores no frames)."""
    return [s for s in ran["json"]["scores"] if s["model_spec"] == spec
            and s.get("domain_key") != VERDICT]


def _table(markdown: str, header: str) -> dict[str, list[str]]:
    """The rows of the Markdown table whose header line starts with ``header``, by name."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = [line.strip("| ").split(" | ") for line in lines[start + 2:lines.index("", start)]]
    return {row[0]: row for row in rows}


def test_a_failed_model_keeps_every_other_cell_and_the_run_exits_1(ran):
    assert ran["code"] == 1
    assert ran["stderr"][-2:] == [
        f"dicc report: error: --model {RAISES}: its forward raised RuntimeError: forward "
        "exploded (--traceback shows where)",
        f"dicc report: error: --model {BROKEN}: its factory broken() raised KeyError: 'no "
        "such weights' (--traceback shows where)"]
    failed = _scores(ran, RAISES)
    assert failed and all(s["failed"].endswith("forward exploded") and "per_image" not in s
                          for s in failed)
    for spec in (LEFT, ran["trained"], "ssd"):
        scores = _scores(ran, spec)
        assert len(scores) == len(failed) and all(s["per_image"] for s in scores), spec
    models = {m["spec"]: m for m in ran["json"]["models"]}
    assert "KeyError: 'no such weights'" in models[BROKEN]["failed"]
    assert models["ssd"]["failed"] is None
    # The cells say why, once per table: one sentence naming the columns, not one each.
    notes = [line for line in ran["markdown"].splitlines() if "forward exploded" in line]
    assert notes and all(line.count("forward exploded") == 1 for line in notes)
    assert any(f"{RAISES} on RDS, RDS, " in line for line in notes)


def test_a_network_that_ignores_a_view_is_attacked_on_the_other(ran):
    attacks = [s for s in _scores(ran, LEFT) if "@" in s["domain_key"]]
    assert {s["domain_key"].split("@")[1] for s in attacks} == {
        f"{method}-4-both" for method in ("fgsm", "pgd", "stereo")}
    assert all(s["pooled"]["all"]["epe"] >= 0 for s in attacks)


def test_the_title_is_neutral_and_the_targets_judge_only_the_projects_models(ran):
    assert ran["markdown"].startswith("# Stereo generalization report (quick)")
    assert "DICC generalization" not in ran["markdown"]
    targets = _table(ran["markdown"], "| model | trained on | RDS, other statistics")
    assert list(targets) == ["ssd"]
    note = ran["markdown"].split("| model | trained on | RDS, other statistics")[1]
    assert f"users' networks ({LEFT}, {RAISES}, {ran['trained']}) are scored" in note


def test_trained_on_puts_a_user_network_in_the_random_dot_protocol(ran):
    first = _table(ran["markdown"], "| model | trained on | EPE | bad-1 | bad-2 | bad-3 | EPE noc")
    assert first[LEFT][1] == "RDS (random dots) (64x96 frames, by hand)"
    assert first[ran["trained"]][1] == "RDS (random dots)"  # from its checkpoint's sidecar


def test_the_models_table_says_where_a_user_networks_weights_come_from(ran):
    models = _table(ran["markdown"], "| model | trained on | training (steps")
    assert models[LEFT][3] == "a user's network (factory) with its own weights (28 parameters)"
    assert models[ran["trained"]][3] == ("checkpoint of a user's network, trained for "
                                         "disparities up to 16 px")
    assert models[ran["trained"]][2] == "0 steps, minutes not recorded"
    assert models[BROKEN][3].startswith("not available (its code failed: --model ur35:broken")
    assert models["ssd"][3] == "no weights: searches the disparity range of each domain"


@pytest.mark.parametrize("text", ["RDS 64x128", "rds(64x128)", "dots", "rds ()"])
def test_a_trained_on_text_that_is_no_domain_key_is_refused_with_the_keys(text, tmp_path,
                                                                         capsys):
    argv = ["report", "--quick", "--out", str(tmp_path / "out"), "--models", "ssd",
            "--trained-on", f"ssd={text}"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        f"dicc report: error: --trained-on 'ssd={text}': {text!r} is no training domain; write "
        "KEY or 'KEY (note)', KEY one of rds, rds-random, photo, photo2, mix, photo-mix, "
        "nothing, unknown, sceneflow, ")
    assert not (tmp_path / "out").exists()


def test_the_help_names_every_training_domain_key():
    from dicc.cli import report as report_cli
    from dicc.evaluation.report.models import TRAINING_DOMAINS

    words = set(re.findall(r"[\w-]+", report_cli.__doc__))
    assert [key for key in TRAINING_DOMAINS if key not in words] == []
