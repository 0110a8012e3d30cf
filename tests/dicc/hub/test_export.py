"""dicc export: an ONNX graph that onnxruntime runs like PyTorch, at sizes it was not traced at.

Skipped without the ``onnx`` extra (pip install 'dicc-stereo[onnx]').
"""

import builtins

import numpy as np
import pytest
import torch

from dicc.cli import main

for _module in ("onnx", "onnxscript", "onnxruntime"):
    pytest.importorskip(_module, reason=f"{_module} missing: pip install 'dicc-stereo[onnx]'")

import onnxruntime  # noqa: E402


def test_dicc_exports_with_dynamic_sizes_and_matches_pytorch(tmp_path, capsys):
    import dicc

    out = tmp_path / "dicc.onnx"
    argv = ["export", "dicc-norefine", "--allow-untrained", "--max-disp", "12", "--size",
            "48x96", "--out", str(out)]
    torch.manual_seed(0)
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "onnxruntime vs PyTorch at 48x96" in printed and "at 96x121" in printed
    # A batch and a size the graph was not traced with, against the same weights in PyTorch.
    torch.manual_seed(0)
    model = dicc.build_model("dicc-norefine", max_disp=12).eval()
    generator = torch.Generator().manual_seed(5)
    left, right = torch.rand(2, 2, 3, 60, 110, generator=generator)
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    disp, entropy = session.run(["disp", "entropy"], {"left": left.numpy(), "right": right.numpy()})
    with torch.no_grad():
        expected = model(left, right)
    assert disp.shape == entropy.shape == (2, 60, 110)
    assert np.abs(disp - expected["disp"].numpy()).max() < 1e-3
    assert np.abs(entropy - expected["entropy"].numpy()).max() < 1e-4


def test_a_mismatch_beyond_the_tolerance_writes_nothing(tmp_path, capsys):
    out = tmp_path / "ssd.onnx"
    argv = ["export", "ssd", "--static", "--size", "48x96", "--max-disp", "12",
            "--tolerance", "-1", "--out", str(out)]
    assert main(argv) == 1
    assert "differs from PyTorch's" in capsys.readouterr().out
    assert not out.exists() and not list(tmp_path.iterdir())


def test_export_usage_errors(tmp_path, capsys, monkeypatch):
    assert main(["export", "sgbm", "--out", str(tmp_path / "x.onnx")]) == 2
    assert "sgbm is not a torch network" in capsys.readouterr().err
    small = ["export", "dicc", "--allow-untrained", "--size", "24x24"]
    assert main([*small, "--out", str(tmp_path / "x.onnx")]) == 2
    assert "below the model's minimum" in capsys.readouterr().err
    real_import = builtins.__import__

    def no_onnxscript(name, *args, **kwargs):
        if name == "onnxscript":
            raise ImportError("no onnxscript", name="onnxscript")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_onnxscript)
    assert main(["export", "ssd", "--out", str(tmp_path / "x.onnx")]) == 2
    assert "pip install 'dicc-stereo[onnx]'" in capsys.readouterr().err
