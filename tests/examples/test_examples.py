"""The example networks of examples/ face both property suites as a user would run them: an
installed suite, ``--stereo-model module:factory`` importable from examples/, a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import torch

import dicc.evaluation.invariance_suite as invariance_suite
from dicc.evaluation.matching_suite import PARAMS

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
sys.path.insert(0, str(EXAMPLES))  # the examples are modules of that folder, not a package
from corrnet import make as make_corrnet  # noqa: E402

SUITES = ["--pyargs", "dicc.evaluation.invariance_suite", "dicc.evaluation.matching_suite"]
INVARIANCE_TESTS = {name for name in vars(invariance_suite) if name.startswith("test_")}
FAST = ["--invariance-examples", "2", "-p", "no:cacheprovider", "-q", "-rs"]


def _run(tmp_path: Path, *args: str) -> tuple[subprocess.CompletedProcess, dict[str, str]]:
    """Run pytest on the installed suites from a folder outside the repository, with examples/
    on PYTHONPATH; (the result, test id -> passed / failed / skipped)."""
    junit = tmp_path / "junit.xml"
    command = [sys.executable, "-m", "pytest", *SUITES, *FAST, f"--junitxml={junit}", *args]
    env = {**os.environ, "PYTHONPATH": str(EXAMPLES)}
    result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True,
                            timeout=600)
    outcomes = {}
    if junit.exists():
        for case in ET.parse(junit).getroot().iter("testcase"):
            kinds = {child.tag for child in case}
            failed = "failed" if kinds & {"failure", "error"} else "passed"
            outcomes[case.get("name")] = "skipped" if "skipped" in kinds else failed
    return result, outcomes


def test_corrnet_passes_both_suites_untrained(tmp_path):
    result, outcomes = _run(tmp_path, "-m", "invariance or matching",
                            "--stereo-model", "corrnet:make")
    assert result.returncode == 0, result.stdout[-3000:]
    assert set(outcomes.values()) == {"passed", "skipped"}
    assert outcomes["test_forward_returns_the_matching_cost[corrnet:make]"] == "passed"
    assert outcomes["test_random_dots_are_matched[corrnet:make]"] == "passed"


def test_each_example_gets_the_verdict_it_deserves(tmp_path):
    left_only = "dicc.evaluation.matching_suite:make_left_only"
    result, outcomes = _run(tmp_path, "-m", "invariance or matching",
                            "--stereo-model", "corr3d:make", "--stereo-model", left_only,
                            "--stereo-model", "regressnet:make")
    assert result.returncode == 1, result.stdout[-3000:]
    # corr3d: a clean matching_cost, but its forward runs 3D convolutions over the volume.
    assert outcomes["test_forward_returns_the_matching_cost[corr3d:make]"] == "failed"
    assert "forward_cost property violated: forward's cost vs matching_cost over shifts " \
           "0..48: max difference" in result.stdout
    # The left-only net matches nothing and ignores its right view.
    assert outcomes[f"test_random_dots_are_matched[{left_only}]"] == "failed"
    assert outcomes[f"test_the_output_depends_on_the_right_view[{left_only}]"] == "failed"
    assert "binocular property violated: replacing the right view by an unrelated one " \
           "changes the disparity by 0.00 px on average (bound: above 2 px)" in result.stdout
    # regressnet: the invariance suite does not apply (skipped, with why); the matching runs.
    invariance = {o for name, o in outcomes.items() if name.endswith("[regressnet:make]")
                  and name.partition("[")[0] in INVARIANCE_TESTS}
    assert invariance == {"skipped"}
    assert "regressnet:make exposes no features()/matching_cost(): the invariance suite " \
           "does not apply; run -m matching" in result.stdout
    assert outcomes["test_random_dots_are_matched[regressnet:make]"] != "skipped"
    assert "no invariance or matching test applies" not in result.stdout


def test_a_model_no_selected_test_applies_to_is_an_error(tmp_path):
    result, outcomes = _run(tmp_path, "-m", "invariance", "--stereo-model", "regressnet:make")
    assert set(outcomes.values()) == {"skipped"}
    assert result.returncode == 1, result.stdout[-3000:]
    lines = [line for line in result.stdout.splitlines() if "no invariance or matching" in line]
    assert lines == ["ERROR: no invariance or matching test applies to regressnet:make: "
                     "regressnet:make exposes no features()/matching_cost(): the invariance "
                     "suite does not apply; run -m matching (dicc.evaluation.matching_suite)"]


def test_torchscript_and_onnx_exports_face_the_matching_suite(tmp_path):
    pytest.importorskip("onnxruntime")
    net = make_corrnet()
    # Traced and exported at the matching suite's frame size, the one size they then run at.
    pair = tuple(torch.rand(1, 3, PARAMS.height, PARAMS.width) for _ in range(2))
    scripted = tmp_path / "corrnet.pt"
    torch.jit.save(torch.jit.trace(net, pair, strict=False), str(scripted))
    onnx_path = tmp_path / "corrnet.onnx"
    torch.onnx.export(net, pair, str(onnx_path), input_names=["left", "right"],
                      output_names=["disp", "cost"], dynamo=False)
    result, outcomes = _run(tmp_path, "-m", "matching", "--stereo-model", str(scripted),
                            "--stereo-model", str(onnx_path))
    assert result.returncode == 0, result.stdout[-3000:]
    assert len(outcomes) == 8 and set(outcomes.values()) == {"passed"}
