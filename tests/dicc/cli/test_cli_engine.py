"""``dicc eval/predict --engine/--precision``: the model run by a dicc.hub.engines engine, and
the one-line errors for an unknown engine, a precision it lacks, or a broken install."""

import json

from dicc.cli import main
from dicc.hub import engines


def test_eval_runs_the_torch_engine_in_bf16_and_records_it(dicc_run, rds_file, tmp_path, cpu_bf16):
    done = dicc_run("eval", "--model", "dicc-rds", "--data", rds_file, "--limit", "1",
                    "--device", "cpu", "--engine", "torch", "--precision", "bf16",
                    "--out", tmp_path / "r.json")
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((tmp_path / "r.json").read_text())
    config = result["eval_config"]
    assert (config["engine"], config["precision"]) == ("torch", "bf16")
    assert len(result["per_image"]) == 1


def test_unknown_engines_and_precisions_are_one_line(rds_file, write_pair, tmp_path, capsys):
    argv = ["eval", "--model", "dicc-rds", "--data", str(rds_file), "--engine", "tensorrt"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dicc eval: error: unknown engine "
                                                    "'tensorrt': choose from torch, compile")
    left, right = write_pair(tmp_path, 48, 96)
    argv = ["predict", str(left), str(right), "--model", "dicc-rds", "--device", "cpu",
            "--engine", "openvino", "--precision", "fp16", "--out", str(tmp_path / "d.png")]
    assert main(argv) == 2
    assert "engine openvino runs fp32, bf16, int8, not 'fp16'" in capsys.readouterr().err


def test_a_broken_engine_package_names_the_extra(write_pair, tmp_path, capsys, monkeypatch):
    # A package that is found but fails to import (a broken wheel, a missing shared library).
    real = engines.importlib.import_module

    def broken(name, *args):
        if name == "onnxruntime":
            raise ImportError("libonnxruntime.so: cannot open shared object file")
        return real(name, *args)

    monkeypatch.setattr(engines.importlib, "import_module", broken)
    left, right = write_pair(tmp_path, 48, 96)
    argv = ["predict", str(left), str(right), "--model", "dicc-rds", "--device", "cpu",
            "--engine", "onnxruntime", "--out", str(tmp_path / "d.png")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "onnxruntime cannot be imported" in err
    assert "pip install 'dicc-stereo[engines]'" in err and not (tmp_path / "d.png").exists()
