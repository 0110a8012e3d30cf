"""The zoo's one training budget: the shipped dicc-mix recipe, started or resumed by one script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from dicc.train import config

ROOT = Path(__file__).resolve().parents[2]
BUDGET = ROOT / "benchmarks" / "zoo" / "budget.toml"
SCRIPT = ROOT / "benchmarks" / "zoo" / "train.sh"
RUN_ONLY = {"model", "out", "resume", "time_limit", "max_disp", "sequence_gamma"}


def test_the_budget_is_the_recipe_of_the_shipped_dicc_mix():
    budget = config.load(BUDGET)
    mix = json.loads((ROOT / "dicc" / "weights" / "dicc-mix.json").read_text())["config"]
    differ = {key for key, value in vars(budget).items() if key in mix
              and (list(value) if isinstance(value, tuple) else value) != mix[key]}
    assert differ <= RUN_ONLY, differ
    assert budget.steps == 3000 and budget.data == "data/mix.h5"


def _run(root: Path, *args: str) -> subprocess.CompletedProcess:
    """The script, copied into `root` (its checkout), with a ``dicc`` that prints its args."""
    script = root / "benchmarks" / "zoo" / "train.sh"
    if not script.exists():
        script.parent.mkdir(parents=True)
        script.write_text(SCRIPT.read_text())
    shim = root / "shim-dicc"
    shim.write_text(f"#!{sys.executable}\nimport sys\nprint(' '.join(sys.argv[1:]))\n")
    shim.chmod(0o755)
    return subprocess.run(["bash", str(script), *args], capture_output=True, text=True,
                          env={**os.environ, "DICC": str(shim)}, cwd=root)


def test_the_script_starts_a_run_then_resumes_it(tmp_path):
    started = _run(tmp_path, "psmnet", "90")
    assert started.returncode == 0, started.stderr
    assert started.stdout.split() == ["train", "--config", "benchmarks/zoo/budget.toml",
                                      "--model", "psmnet", "--out", "runs/zoo-psmnet",
                                      "--seed", "0", "--time-limit", "90"]
    seeded = _run(tmp_path, "psmnet", "90", "1")  # another seed: a run of its own
    assert seeded.stdout.split()[5:9] == ["--out", "runs/zoo-psmnet-seed1", "--seed", "1"]
    run = tmp_path / "runs" / "zoo-psmnet"
    run.mkdir(parents=True)
    (run / "config.toml").write_text("")
    (run / "last.json").write_text(json.dumps({"step": 700, "total_steps": 3000,
                                               "train_minutes": 41.6}))
    resumed = _run(tmp_path, "psmnet", "30")
    assert resumed.stdout.split() == ["train", "--resume", "runs/zoo-psmnet",
                                      "--time-limit", "30"]
    progress = _run(tmp_path).stdout
    assert "psmnet: 700 of 3000 steps, 42 min" in progress and "gwcnet: not started" in progress


def test_an_unknown_network_or_no_minutes_is_a_usage_error(tmp_path):
    unknown = _run(tmp_path, "alexnet", "10")
    assert unknown.returncode == 2 and "unknown network alexnet" in unknown.stderr
    assert _run(tmp_path, "psmnet").returncode != 0
