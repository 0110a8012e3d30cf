"""Engine ``auto``, the default of the plain calls: the measured fastest engine for a project
model with a checkpoint's weights on the CPU (dicc.hub.engines.FASTEST), torch otherwise,
saying so on stderr; $DICC_ENGINE; the fallback to torch when a build fails; what
``dicc eval`` records. The export is conftest.py's stand-in.
"""

from __future__ import annotations

import importlib.util
import json

import pytest
import torch

import dicc
from dicc.cli import main
from dicc.errors import UsageError
from dicc.hub import engines
from dicc.hub.engines import AutoEngine, TorchEngine, choose_engine, default_engine
from dicc.hub.resolve import resolve_model


@pytest.fixture
def auto(monkeypatch, cache_dir) -> None:
    """The default engine as a user has it (the suite sets DICC_ENGINE=torch)."""
    monkeypatch.delenv("DICC_ENGINE", raising=False)


def _pair() -> tuple[torch.Tensor, torch.Tensor]:
    return torch.rand(1, 3, 48, 96), torch.rand(1, 3, 48, 96)


def test_choose_engine_takes_the_table_for_measured_trained_models_on_the_cpu(monkeypatch):
    trained = dicc.load_pretrained("dicc-rds-random")  # the default net: dicc-lite
    engine, precision, why = choose_engine(trained, "fp32")
    assert (engine, precision) == ("onnxruntime", "fp32") and why.startswith("dicc-lite fp32")
    assert choose_engine(dicc.load_pretrained("dicc-rds"), "int8")[0] == "openvino"  # U-Net
    assert choose_engine(trained, "bf16")[0] == "torch"
    fresh = dicc.build_model("dicc", max_disp=12)
    assert "no trained weights" in choose_engine(fresh, "fp32")[2]
    assert "your own" in choose_engine(torch.nn.Conv2d(6, 1, 3), "fp32")[2]
    assert "on cuda" in choose_engine(trained, "fp32", "cuda")[2]
    other = dicc.build_model("dicc-warp", max_disp=12)
    other.checkpoint_info = {}
    assert "not dicc-warp" in choose_engine(other, "fp32")[2]
    with pytest.raises(UsageError, match="int8 runs by a graph engine only.*not dicc-warp.*"
                                         "engine='openvino'"):
        choose_engine(other, "int8")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("onnxruntime", "nncf")
                        else real(name, *a))
    assert choose_engine(trained, "fp32")[:2] == ("torch", "fp32")  # not installed: torch
    with pytest.raises(UsageError, match=r"openvino needs nncf, not installed: pip install"):
        choose_engine(trained, "int8")


def test_dicc_engine_sets_the_default_and_a_wrong_value_is_one_line(monkeypatch, capsys):
    monkeypatch.delenv("DICC_ENGINE")
    assert default_engine() == "auto"
    monkeypatch.setenv("DICC_ENGINE", "openvino")
    assert default_engine() == "openvino"
    monkeypatch.setenv("DICC_ENGINE", "tensorrt")
    with pytest.raises(UsageError, match="DICC_ENGINE='tensorrt' is not an engine: set it to "
                                         "one of torch, compile, onnxruntime, openvino, auto"):
        dicc.load_pretrained("dicc-rds", precision="fp32")
    assert main(["predict", "--data", "motorcycle", "--model", "sgbm"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "DICC_ENGINE='tensorrt' is not an engine" in err


@pytest.fixture
def every_size(monkeypatch) -> None:
    """auto's graph engine band opened to the tests' small pairs."""
    monkeypatch.setattr(engines, "GRAPH_MIN_PIXELS", 0)


def test_load_pretrained_runs_the_fastest_engine_and_says_so(auto, exports, every_size, capsys,
                                                             monkeypatch):
    model = dicc.load_pretrained("dicc-rds-random", precision="fp32")
    assert isinstance(model, AutoEngine) and (model.engine, model.precision) == (
        "onnxruntime", "fp32")
    assert not exports  # built at the first input it runs
    assert model(*_pair())["disp"].shape == (1, 48, 96) and len(exports) == 1
    model(*_pair())
    assert len(exports) == 1 and model.engine == "onnxruntime"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        "dicc: running onnxruntime fp32 for inputs of 0-600,000 pixels and torch for the rest "
        "(engine auto; dicc-lite fp32: measured faster")
    assert "built at the first such input, once (about a minute)" in err
    assert "--engine torch or engine='torch'" in err
    monkeypatch.setattr(engines, "export_graph", lambda *a, **k: pytest.fail("exported"))
    again = dicc.load_pretrained("dicc-rds-random", precision="fp32")
    again(*_pair())
    assert again.engine == "onnxruntime" and "read from the engine cache" in \
        capsys.readouterr().err
    plain = dicc.load_pretrained("dicc-rds-random", precision="fp32", engine="torch")
    assert isinstance(plain, TorchEngine) and not capsys.readouterr().err
    assert type(dicc.load_pretrained("dicc-rds-random")).__name__ == "DICC"  # unchanged


def test_inputs_outside_the_measured_band_run_torch_and_build_nothing(auto, exports, capsys):
    model = dicc.load_pretrained("dicc-rds-random", precision="fp32")
    assert (model.low, model.high) == (engines.GRAPH_MIN_PIXELS, engines.GRAPH_MAX_PIXELS)
    left, right = _pair()
    expected = dicc.load_pretrained("dicc-rds-random", precision="fp32", engine="torch")
    small = model(left, right)["disp"]  # 4,608 pixels: below the band
    assert torch.equal(small, expected(left, right)["disp"]) and not exports
    assert model.engine == "torch"  # what ran
    model.low = 0
    graph = model(left, right)["disp"]
    assert len(exports) == 1 and not torch.equal(graph, small)  # the stand-in graph differs
    assert model.engine == "torch+onnxruntime"
    model.high = 48 * 96 - 1  # this pair is one pixel too many: above the memory bound
    assert torch.equal(model(left, right)["disp"], small) and len(exports) == 1


def test_int8_reaches_openvino_and_bf16_torch(auto, exports, capsys):
    pytest.importorskip("nncf")
    stem = dicc.hub.checkpoint.pretrained_path("dicc-rds-random")
    model = dicc.load_checkpoint(stem, precision="int8")
    assert (model.engine, model.precision) == ("openvino", "int8")
    assert model(*_pair())["disp"].shape == (1, 48, 96)
    assert isinstance(dicc.load_checkpoint(stem, precision="bf16"), TorchEngine)


def test_a_failed_build_runs_torch_with_a_note_naming_the_failure(auto, monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise RuntimeError("Failed to export the model\nwith many lines of trace")

    monkeypatch.setattr(engines, "export_graph", broken)
    monkeypatch.setattr(engines, "GRAPH_MIN_PIXELS", 0)
    model = dicc.load_pretrained("dicc-rds-random", precision="fp32")
    for _ in range(2):  # the build is tried once
        assert model(*_pair())["disp"].shape == (1, 48, 96)
    assert model.engine == "torch"
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and lines[1] == ("dicc: onnxruntime could not build the model "
                                            "(RuntimeError: Failed to export the model): "
                                            "running torch")


def test_the_default_call_of_eval_and_predict_is_auto(auto, exports, monkeypatch):
    # auto's graph engine where it picks one, else the model as loaded; every range it binds
    loaded = resolve_model("dicc-rds-random", engine="auto")
    assert (loaded.engine, loaded.precision) == ("onnxruntime", "fp32")
    fresh = resolve_model("dicc-norefine", engine="auto", allow_untrained=True)
    assert fresh.engine is None and fresh.range_open
    assert fresh.bind(24).engine is None and fresh.model.max_disp == 24
    forced = resolve_model("dicc-norefine", engine="torch", allow_untrained=True)
    assert forced.bind(24).engine == "torch" and forced.model.max_disp == 24
    assert resolve_model("sgbm", engine="auto").engine is None


def test_dicc_eval_records_the_engine_that_ran(auto, exports, every_size, make_rds, tmp_path,
                                              monkeypatch, capsys):
    data = make_rds(tmp_path / "rds.h5")
    argv = ["eval", "--model", "dicc-rds-random", "--data", str(data), "--limit", "1",
            "--device", "cpu", "--warmup", "0", "--out", str(tmp_path / "auto.json")]
    assert main(argv) == 0
    record = json.loads((tmp_path / "auto.json").read_text())["model"]
    assert (record["engine"], record["precision"]) == ("onnxruntime", "fp32")
    assert "dicc: running onnxruntime fp32 for inputs of" in capsys.readouterr().err
    monkeypatch.setenv("DICC_ENGINE", "torch")
    assert main([*argv[:-1], str(tmp_path / "torch.json")]) == 0
    record = json.loads((tmp_path / "torch.json").read_text())["model"]
    assert (record["engine"], record["precision"]) == (None, None)  # the model as loaded
    monkeypatch.delenv("DICC_ENGINE")
    assert main([*argv[:-1], str(tmp_path / "opt-out.json"), "--engine", "torch"]) == 0
    record = json.loads((tmp_path / "opt-out.json").read_text())["model"]
    assert (record["engine"], record["precision"]) == ("torch", "fp32")
    assert "engine auto" not in capsys.readouterr().err
