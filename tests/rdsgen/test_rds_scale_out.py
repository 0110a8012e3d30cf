"""docs/scale-out.md: its Slurm array script and Kubernetes indexed Job, run as the
schedulers would (one process per index, the index in the scheduler's variable), then
merged, give the file of a one-machine run."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "scale-out.md"
# `rdsgen` in the scripts: this interpreter's rdsgen, with tiny frames appended (the last
# value of an option wins), dots only so that no photo is loaded. --merge takes none.
SHIM = (f'rdsgen() {{ case " $* " in *" --merge "*) "{sys.executable}" -m rdsgen.cli "$@";; '
        f'*) "{sys.executable}" -m rdsgen.cli "$@" --n 9 --height 32 --width 64 '
        '--max-disp 12 --texture dots --workers 1;; esac; }\n')


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", DOC.read_text(), re.S)


def run(shell: str, script: str, cwd: Path, **env: str) -> None:
    result = subprocess.run([shell, "-c", SHIM + script], cwd=cwd, capture_output=True,
                            text=True, env={"PATH": "/usr/bin:/bin", **env})
    assert result.returncode == 0, result.stderr


def one_machine(tmp_path: Path, script: str) -> bytes:
    """The file that the shard line of `script` writes without --shard, on one machine."""
    line = re.search(r"rdsgen --n .*?--shard", script.replace("\\\n", " "), re.S).group(0)
    run("bash", line.removesuffix("--shard") + " --out single.h5", tmp_path)
    return (tmp_path / "single.h5").read_bytes()


@pytest.mark.parametrize("scheduler", ["slurm", "kubernetes"])
def test_the_documented_array_merges_into_the_one_machine_file(tmp_path, scheduler):
    if scheduler == "slurm":
        script = next(b for b in blocks("bash") if "SLURM_ARRAY_TASK_ID" in b)
        first, last = map(int, re.search(r"--array=(\d+)-(\d+)", script).groups())
        for index in range(first, last + 1):
            run("bash", script, tmp_path, SLURM_ARRAY_TASK_ID=str(index),
                SLURM_CPUS_PER_TASK="1")
        submit = next(b for b in blocks("bash") if "--dependency" in b)
        merge = re.search(r"--wrap '(.*)'", submit).group(1)
        merged = tmp_path / "rds.h5"
    else:
        manifest = blocks("yaml")[0]
        tasks = int(re.search(r"completions: (\d+)", manifest).group(1))
        body = re.search(r"args:\n\s*- \|\n((?:          .*\n)+)", manifest).group(1)
        script = textwrap.dedent(body).replace("/data", str(tmp_path))
        for index in range(tasks):
            run("sh", script, tmp_path, JOB_COMPLETION_INDEX=str(index))
        merge = next(b for b in blocks("bash") if "/data/shards" in b)
        merge = merge.replace("/data", str(tmp_path))
        merged = tmp_path / "rds.h5"
        tasks_written = sorted(p.name for p in (tmp_path / "shards").iterdir())
        assert tasks_written == [f"rds-{k}of{tasks}.h5" for k in range(1, tasks + 1)]
    run("bash", merge, tmp_path)
    assert merged.read_bytes() == one_machine(tmp_path, script)
