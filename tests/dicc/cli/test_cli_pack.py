"""`dicc pack` on the command line: what it wrote, and a mistake answered in one line."""

from __future__ import annotations

import json

import dicc
from dicc.cli import main
from dicc.hub import checkpoint


def test_cli_packs_and_answers_a_mistake_in_one_line(tmp_path, capsys):
    source, out = tmp_path / "last", tmp_path / "packed"
    checkpoint.save_checkpoint(dicc.build_model("dicc-norefine", max_disp=12), source,
                               extra={"command": "dicc train --model dicc-norefine",
                                      "device": "A CPU, fp32"})
    argv = ["pack", str(source), "--out", str(out), "--data-command", "rdsgen --n 6"]
    assert main(argv) == 0
    assert f"wrote {out}.safetensors (fp16)" in capsys.readouterr().out
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert sidecar["data_command"] == "rdsgen --n 6" and sidecar["dtype"] == "float16"
    assert main(argv) == 2  # exists, no --force
    assert main(["pack", str(tmp_path / "missing"), "--out", str(tmp_path / "y")]) == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert errors[0].startswith("dicc pack: error: ") and "--force" in errors[0]
    assert errors[1].startswith("dicc pack: error: no checkpoint at ") and len(errors) == 2
