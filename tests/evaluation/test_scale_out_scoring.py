"""docs/scale-out.md's report array (Slurm) and robustness Job (Kubernetes), run as their
schedulers would (one process per index, the index in the scheduler's variable), then merged,
give what one machine gives: the report's scores, the sweep's CSV byte for byte."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rdsgen.cli import main as rdsgen_main

DOC = Path(__file__).resolve().parents[2] / "docs" / "scale-out.md"
# The scripts' `dicc`: this interpreter's, with the scripts' --shard, --out and --merge and
# tiny settings in place of theirs (their models and frames would take hours here).
TINY = {
    "report": ["--quick", "--models", "ssd", "sgbm", "--frames", "1", "--no-motorcycle",
               "--threads", "1"],
    "robustness": ["--model", "ssd", "--model", "sgbm", "--frames", "2", "--corruptions",
                   "gaussian_noise", "--severities", "2", "--attacks", "fgsm", "--eps", "4",
                   "--consistent", "--threads", "1", "--split", "train"],
}
SHIM = '''import subprocess, sys
command, args = sys.argv[1], sys.argv[2:]
kept, flag = [], None
for arg in args:
    if arg.startswith("--"):
        flag = arg
        kept += [arg] if arg in ("--shard", "--out", "--merge") else []
    elif flag in ("--shard", "--out", "--merge"):
        kept.append(arg)
extra = [] if "--merge" in kept else {tiny}[command] + {data}
sys.exit(subprocess.call([{python!r}, "-m", "dicc", command, *kept, *extra]))
'''


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", DOC.read_text(), re.S)


@pytest.fixture(scope="module")
def shim(tmp_path_factory) -> Path:
    """A folder with the shim `dicc` on PATH, the data and the report's frame cache."""
    root = tmp_path_factory.mktemp("scoring-scale-out")
    assert rdsgen_main(["--n", "12", "--seed", "4", "--height", "64", "--width", "96",
                        "--max-disp", "12", "--out", str(root / "x.h5")]) == 0
    data = {"report": ["--cache", str(root / "cache")],
            "robustness": ["--data", str(root / "x.h5")]}
    bin_dir = root / "bin"
    bin_dir.mkdir()
    (bin_dir / "dicc").write_text("#!" + sys.executable + "\n" + SHIM.format(
        tiny=json.dumps(TINY), data=f"{json.dumps(data)}[command]", python=sys.executable))
    (bin_dir / "dicc").chmod(0o755)
    return root


def run(shell: str, script: str, cwd: Path, bin_dir: Path, **env: str) -> None:
    result = subprocess.run([shell, "-c", script], cwd=cwd, capture_output=True, text=True,
                            env={"PATH": f"{bin_dir}:/usr/bin:/bin", **env})
    assert result.returncode == 0, result.stderr[-2000:]


def _numbers(score: dict) -> dict:
    kept = {k: v for k, v in score.items() if k not in ("runtime", "memory", "per_image")}
    kept["rows"] = [{k: v for k, v in r.items() if k != "runtime_s"}
                    for r in score.get("per_image", [])]
    return kept


# Slow (over a minute): outside the default suite; .ci/run runs it.
@pytest.mark.slow
def test_the_report_array_merges_into_the_one_machine_report(shim, tmp_path):
    script = next(b for b in blocks("bash") if "dicc report --models" in b)
    first, last = map(int, re.search(r"--array=(\d+)-(\d+)", script).groups())
    for index in range(first, last + 1):
        run("bash", script, tmp_path, shim / "bin", SLURM_ARRAY_TASK_ID=str(index),
            SLURM_CPUS_PER_TASK="1")
    submit = next(b for b in blocks("bash") if "dicc report --merge" in b)
    run("bash", re.search(r"--wrap '(.*)'", submit).group(1), tmp_path, shim / "bin")
    run("bash", "dicc report --out single", tmp_path, shim / "bin")
    merged, single = (json.loads((tmp_path / name / "report.json").read_text())
                      for name in ("report", "single"))
    assert [_numbers(s) for s in merged["scores"]] == [_numbers(s) for s in single["scores"]]


def test_the_robustness_job_merges_into_the_one_machine_sweep(shim, tmp_path):
    manifest = next(b for b in blocks("yaml") if "dicc robustness" in b)
    tasks = int(re.search(r"completions: (\d+)", manifest).group(1))
    body = re.search(r"args:\n\s*- \|\n((?:          .*\n)+)", manifest).group(1)
    script = textwrap.dedent(body).replace("/data", str(tmp_path))
    for index in range(tasks):
        run("sh", script, tmp_path, shim / "bin", JOB_COMPLETION_INDEX=str(index))
    merge = next(b for b in blocks("bash") if "dicc robustness --merge" in b)
    run("bash", merge.replace("/data", str(tmp_path)), tmp_path, shim / "bin")
    run("bash", "dicc robustness --out single", tmp_path, shim / "bin")
    assert ((tmp_path / "robustness" / "robustness.csv").read_bytes()
            == (tmp_path / "single" / "robustness.csv").read_bytes())
