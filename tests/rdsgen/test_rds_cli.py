"""The rdsgen command: in-process through rdsgen.cli.main, plus real processes for signals."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import matplotlib.image
import pytest

from rdsgen.cli import main
from rdsgen.io import read_frame, read_params

SMALL = ["--height", "48", "--width", "96", "--max-disp", "24", "--min-disp", "2"]
SUMMARY = re.compile(r"wrote (\S+): (\d+) frames in [\d.]+ s, [\d.]+ frames/s, (\d+) bytes")


@pytest.mark.parametrize("args, flag", [
    (["--n", "0"], "--n"),
    (["--n", "-3"], "--n"),
    (["--max-disp", "96"], "--max-disp"),
    (["--max-disp", "200"], "--max-disp"),
    (["--min-disp", "30"], "--min-disp"),
    (["--dot-density", "0"], "--dot-density"),
    (["--dot-density", "1.2"], "--dot-density"),
    (["--shard", "3/2"], "--shard"),
    (["--shard", "0/2"], "--shard"),
    (["--shard", "half"], "--shard"),
    (["--workers", "0"], "--workers"),
    (["--n", "ten"], "--n"),
    (["--texture", "wood"], "--texture"),
    (["--colour", "red"], "--colour"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, args, flag):
    out = tmp_path / "rds.h5"
    assert main([*SMALL, *args, "--out", str(out)]) == 2  # the later option wins
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rdsgen: error: ") and flag in err
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_path_exits_2(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    assert main([*SMALL, "--n", "2", "--out", str(blocker / "rds.h5")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a folder" in err
    assert main([*SMALL, "--n", "2", "--out", str(tmp_path)]) == 2  # a directory
    assert "directory" in capsys.readouterr().err


def test_run_prints_a_summary_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "sub" / "rds.h5"
    assert main([*SMALL, "--n", "6", "--seed", "3", "--workers", "1", "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    match = SUMMARY.fullmatch(line.split(" (")[0])
    assert match and int(match.group(2)) == 6 and int(match.group(3)) == out.stat().st_size
    params = read_params(out)
    assert (params.n, params.seed, params.width, params.n_test) == (6, 3, 96, 1)

    before = out.read_bytes()
    assert main([*SMALL, "--n", "6", "--seed", "4", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_bytes() == before
    assert main([*SMALL, "--n", "6", "--seed", "4", "--out", str(out), "--force"]) == 0
    assert read_params(out).seed == 4


def test_preview_is_a_png_grid(tmp_path, capsys):
    out, png = tmp_path / "rds.h5", tmp_path / "look" / "preview.png"
    assert main([*SMALL, "--n", "3", "--out", str(out), "--preview", str(png)]) == 0
    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 3 * image.shape[0] / 2


def test_shards_then_merge_through_the_command(tmp_path, capsys):
    common = [*SMALL, "--n", "5", "--seed", "2"]
    assert main([*common, "--out", str(tmp_path / "one.h5")]) == 0
    parts = []
    for k in (1, 2):
        parts.append(str(tmp_path / f"p{k}.h5"))
        assert main([*common, "--shard", f"{k}/2", "--out", parts[-1]]) == 0
    assert main(["--merge", *parts, "--out", str(tmp_path / "m.h5"), "--copy"]) == 0
    assert (tmp_path / "m.h5").read_bytes() == (tmp_path / "one.h5").read_bytes()
    assert main(["--merge", *parts, "--shard", "1/2", "--out", str(tmp_path / "x.h5")]) == 2


def _wait_for_temp_file(folder, proc, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any(p.name.endswith(".tmp") for p in folder.iterdir()):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the run never started writing")


@pytest.mark.parametrize("sig, code, workers", [(signal.SIGTERM, 143, 1),
                                                 (signal.SIGINT, 130, 2)])
def test_an_interrupted_process_leaves_no_partial_file(tmp_path, sig, code, workers):
    """A real `rdsgen` process, stopped by a signal while writing: exit code 128 + signal,
    one line on stderr, neither rds.h5 nor its temporary file left behind."""
    out = tmp_path / "rds.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rdsgen.cli", *SMALL, "--n", "100000", "--workers",
         str(workers), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_temp_file(tmp_path, proc)
        time.sleep(0.3)  # let it write some frames
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == code
    assert err.count("\n") == 1 and "unfinished output was removed" in err
    assert list(tmp_path.iterdir()) == []


def test_frames_written_by_the_command_are_readable(tmp_path, capsys):
    out = tmp_path / "rds.h5"
    assert main([*SMALL, "--n", "2", "--texture", "photo", "--correlation", "-1",
                 "--out", str(out)]) == 0
    frame = read_frame(out, "train", 0)
    assert frame["left"].shape == (48, 96) and (frame["left"] > 0).mean() > 0.8
