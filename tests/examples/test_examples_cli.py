"""Each example network goes through every tool as a user's --model: eval, predict, report
--quick and bench (package.module:factory), and a TorchScript and an ONNX export of one of them
through eval."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from dicc.cli import main
from rdsgen import RDSParams
from rdsgen.generate import write_dataset

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SPECS = ("corrnet:make", "corr3d:make", "regressnet:make")
TINY = RDSParams(n=4, test_fraction=0.5, height=48, width=96, max_disp=12.0, min_disp=2.0,
                 max_objects=2, seed=5)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("examples")
    write_dataset(TINY, root / "rds.h5", workers=1)
    import h5py

    with h5py.File(root / "rds.h5") as f:
        for side in ("left", "right"):
            Image.fromarray(f["test"][side][0]).save(root / f"{side}.png")
    return {"root": root, "rds": root / "rds.h5"}


@pytest.fixture
def examples_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))


@pytest.mark.parametrize("spec", SPECS)
def test_eval_and_predict_take_each_example(tiny, spec, examples_on_path, tmp_path):
    out = tmp_path / "eval.json"
    assert main(["eval", "--model", spec, "--data", str(tiny["rds"]), "--split", "test",
                 "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["model"]["spec"] == spec and result["model"]["source"] == "factory"
    assert np.isfinite(result["aggregate"]["pooled"]["all"]["epe"])
    picture = tmp_path / "disp.png"
    assert main(["predict", str(tiny["root"] / "left.png"), str(tiny["root"] / "right.png"),
                 "--model", spec, "--out", str(picture)]) == 0
    assert picture.read_bytes().startswith(b"\x89PNG")


def test_a_user_module_runs_from_its_own_folder_through_the_command(tiny):
    # As a user types it: the module lies in the current folder, nothing on PYTHONPATH.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run(
        [sys.executable, "-m", "dicc", "eval", "--model", "corrnet:make", "--data",
         str(tiny["rds"]), "--split", "test"], cwd=EXAMPLES, env=env, capture_output=True,
        text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "corrnet:make" in result.stdout


def test_report_quick_and_bench_take_a_user_network(tiny, examples_on_path, tmp_path):
    out = tmp_path / "report"
    assert main(["report", "--quick", "--model", "corrnet:make", "--out", str(out),
                 "--cache", str(tmp_path / "cache"), "--frames", "1", "--sweep-frames", "1",
                 "--sweep-points", "2", "--real-scale", "8", "--no-motorcycle",
                 "--model-label", "corrnet:make=CorrNet (example)", "--threads", "1"]) == 0
    assert "CorrNet (example)" in (out / "report.md").read_text()
    bench = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--models", "corrnet:make", "--sizes", "48x96:12",
                 "--in-process", "--no-peak", "--no-flops", "--json", str(bench)]) == 0
    (row,) = json.loads(bench.read_text())["rows"]
    assert not row.get("error") and row["latency_ms"] > 0


def test_torchscript_and_onnx_exports_of_an_example_are_models(tiny, examples_on_path, tmp_path):
    pytest.importorskip("onnxruntime")
    from corrnet import make

    net = make(max_disp=12).eval()
    pair = tuple(torch.rand(1, 3, 48, 96) for _ in range(2))
    scripted, graph = tmp_path / "corrnet.pt", tmp_path / "corrnet.onnx"
    torch.jit.save(torch.jit.trace(net, pair, strict=False), str(scripted))
    torch.onnx.export(net, pair, str(graph), input_names=["left", "right"], dynamo=False)
    epes = []
    for spec in ("corrnet:make?max_disp=12", str(scripted), str(graph)):
        out = tmp_path / "eval.json"
        assert main(["eval", "--model", spec, "--data", str(tiny["rds"]), "--split", "test",
                     "--out", str(out)]) == 0
        epes.append(json.loads(out.read_text())["aggregate"]["pooled"]["all"]["epe"])
    assert epes[1] == pytest.approx(epes[0], abs=1e-4)
    assert epes[2] == pytest.approx(epes[0], abs=1e-3)
