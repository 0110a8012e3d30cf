"""Help and usage errors answer before torch is imported: building every subcommand's parser
is all that ``dicc --help`` and ``dicc train --help`` need."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dicc.cli import SUBCOMMANDS


def _loads_torch(argv: list[str]) -> tuple[int, bool]:
    code = ("import sys\nimport dicc.cli\n"
            "try:\n    code = dicc.cli.main(sys.argv[1:])\nexcept SystemExit as exit:\n"
            "    code = exit.code\nprint(code, 'torch' in sys.modules)\n")
    result = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True,
                            text=True, timeout=120)
    status, loaded = result.stdout.split()[-2:]
    return int(status), loaded == "True"


@pytest.mark.parametrize("argv", [["--help"], *([name, "--help"] for name in SUBCOMMANDS)],
                         ids=lambda argv: " ".join(argv))
def test_help_does_not_import_torch(argv):
    assert _loads_torch(argv) == (0, False)


def test_a_bad_training_flag_is_refused_before_torch_is_imported():
    # the config check (dicc.train.config, dicc.precisions) runs without torch
    status, loaded = _loads_torch(["train", "--data", "x.h5", "--set", "precision=fp8"])
    assert status == 2 and not loaded
