"""A user's model that exits, hangs or is interrupted, through ``dicc eval / predict / bench /
robustness / report`` (issue 36, items 9 and 20): its exit is its own one-line failure (exit
1, no results file), from Python in this process or from C under the command's supervisor;
``--model-timeout`` stops a hung call and names the model and the frame; Ctrl-C during a
model call names them too (exit 130)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dicc.cli import main

MODULE = "um36x"
# The network's calls: 1 is the check at load (a random pair), 2 and 3 are test frames 0 and
# 1 (--warmup 0): the "late" modes misbehave on frame 1, so messages must name that frame.
SOURCE = textwrap.dedent('''
    import ctypes, os, signal, sys, time
    import multiprocessing
    import torch
    from torch import nn

    class Net(nn.Module):
        def __init__(self, mode="ok", max_disp=16):
            super().__init__()
            self.mode, self.max_disp, self.calls = mode, max_disp, 0

        def forward(self, left, right):
            self.calls += 1
            late = self.calls >= 3
            if self.mode == "exit":
                sys.exit(0)
            if self.mode == "osexit":
                os._exit(0)
            if self.mode == "cexit" and late:
                ctypes.CDLL(None)._exit(0)
            if self.mode == "childcexit" and multiprocessing.parent_process() is not None:
                ctypes.CDLL(None)._exit(0)  # only in bench's measuring process
            if self.mode == "hang" and late:
                open("hanging", "w").close()
                time.sleep(600)
            if self.mode == "stuck" and late:  # as a call stuck in C: the alarm never lands
                signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
                open("hanging", "w").close()
                time.sleep(600)
            if self.mode == "ctrlc" and late:
                raise KeyboardInterrupt  # what SIGINT raises in the main thread
            batch, _, height, width = left.shape
            return torch.full((batch, height, width), 4.0)

    def make(mode="ok", max_disp=16):
        if mode == "factoryexit":
            sys.exit(3)
        if mode == "factoryosexit":
            os._exit(0)
        return Net(mode, max_disp)
''')


@pytest.fixture
def user_model(install_module, rds_file):
    """``um36x:make?mode=...`` importable, the working folder `tmp_path`; the RDS file."""
    install_module(MODULE, SOURCE)
    return rds_file


def _argv(command: str, data: Path, mode: str) -> list[str]:
    spec = f"{MODULE}:make?mode={mode}"
    return {
        "eval": ["eval", "--model", spec, "--data", str(data), "--limit", "2", "--warmup", "0",
                 "--out", "e.json"],
        "predict": ["predict", "--model", spec, "--data", str(data), "--limit", "1",
                    "--no-check", "--out", "p.png"],
        "bench": ["bench", "--models", spec, "--sizes", "48x96:16", "--in-process", "--no-peak",
                  "--no-flops", "--repeats", "1", "--json", "b.json"],
        "robustness": ["robustness", "--model", spec, "--data", str(data), "--frames", "2",
                       "--corruptions", "gaussian_noise", "--severities", "1", "--attacks",
                       "none", "--views", "both", "--out", "rob"],
        "report": ["report", "--quick", "--models", spec, "--rds", str(data),
                   "--no-motorcycle", "--threads", "1", "--out", "rep"],
    }[command] + ["--device", "cpu"]


def _one_line(text: str) -> str:
    assert text.count("\n") == 1, text
    return text.strip()


def _written() -> list[str]:
    return sorted(p.name for p in Path.cwd().iterdir() if p.name != f"{MODULE}.py"
                  and p.name != "__pycache__")


@pytest.mark.parametrize(("command", "mode", "did"), [
    ("eval", "exit", "its forward called sys.exit(0)"),
    ("eval", "osexit", "its forward called os._exit(0)"),
    ("eval", "factoryexit", "its factory make() called sys.exit(3)"),
    ("eval", "factoryosexit", "its factory make() called os._exit(0)"),
    ("predict", "osexit", "its forward called os._exit(0)"),
    ("bench", "exit", "its forward called sys.exit(0)"),
])
def test_a_models_exit_from_python_is_its_one_line_failure(user_model, capsys, command, mode,
                                                           did):
    # Item 9: exit 0, no output, no results file (os._exit here would end pytest itself).
    assert main(_argv(command, user_model, mode)) == 1
    assert _one_line(capsys.readouterr().err) == (
        f"dicc {command}: error: --model {MODULE}:make?mode={mode}: {did} "
        "(--traceback shows where)")
    assert _written() == []


def test_a_models_exit_from_c_fails_the_supervised_command(user_model, dicc_run):
    # Item 9: an exit no Python guard sees (ctypes' _exit) ended `dicc eval` with exit 0.
    done = dicc_run(*_argv("eval", user_model, "cexit"))
    assert done.returncode == 1, done.stderr
    assert _one_line(done.stderr) == (
        f"dicc eval: error: --model {MODULE}:make?mode=cexit: its forward ended the process "
        f"(exit code 0) on frame 1 ({user_model}::test/1)")
    assert _written() == []


def test_a_bench_case_whose_process_ended_without_its_result_is_a_failed_row(user_model,
                                                                            capsys):
    # Item 9: the measuring process (isolated) exits 0 from C while it builds the model.
    argv = [a for a in _argv("bench", user_model, "childcexit") if a != "--in-process"]
    assert main(argv) == 0
    (row,) = json.loads(Path("b.json").read_text())["rows"]
    assert row["error"] == (
        f"measurement process ended without its result: exit code 0, while --model "
        f"{MODULE}:make?mode=childcexit: its forward on a random 32x64 pair (its check at "
        "load) ran")
    assert "error: measurement process ended without its result" in capsys.readouterr().out


@pytest.mark.parametrize("command", ["eval", "robustness", "report"])
def test_model_timeout_stops_a_hung_call_naming_the_model_and_the_frame(user_model, capsys,
                                                                         command):
    # Item 20: a hung model hung these commands for ever.
    handler, start = signal.getsignal(signal.SIGALRM), time.monotonic()
    assert main([*_argv(command, user_model, "hang"), "--model-timeout", "0.5"]) == 1
    assert time.monotonic() - start < 120
    err = capsys.readouterr().err
    # The report logs each evaluation it starts ("dicc report: [1] ..."): the error is last.
    line = err.strip().splitlines()[-1] if command == "report" else _one_line(err)
    assert line.startswith(f"dicc {command}: error: --model {MODULE}:make?mode=hang: its "
                           "forward did not return within 0.5 s on frame "), line
    assert line.endswith("(interrupted; --model-timeout sets the bound)"), line
    if command == "eval":
        assert f"on frame 1 ({user_model}::test/1)" in line
        assert not Path("e.json").exists()
    assert signal.getsignal(signal.SIGALRM) == handler  # restored, whatever it was


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_model_timeout_is_checked(user_model, refused, value):
    refused([*_argv("eval", user_model, "ok"), "--model-timeout", value],
            f"--model-timeout must be a positive number of seconds, got {float(value)!r}")


def test_a_call_the_timer_cannot_interrupt_is_killed_by_the_supervisor(user_model, dicc_run):
    # Item 20: a call stuck in C (here: SIGALRM blocked) outlives the in-process timer.
    done = dicc_run(*_argv("eval", user_model, "stuck"), "--model-timeout", "1")
    assert done.returncode == 1, done.stderr
    assert _one_line(done.stderr) == (
        f"dicc eval: error: --model {MODULE}:make?mode=stuck: its forward did not return "
        f"within 1 s on frame 1 ({user_model}::test/1), and the timer could not interrupt it "
        "(stuck in C code, or SIGALRM blocked): its process was killed")
    assert not Path("e.json").exists()


def test_ctrl_c_during_a_model_call_names_the_model_and_the_frame(user_model, capsys):
    assert main(_argv("eval", user_model, "ctrlc")) == 130
    assert _one_line(capsys.readouterr().err) == (
        f"dicc eval: interrupted during --model {MODULE}:make?mode=ctrlc: its forward on "
        f"frame 1 ({user_model}::test/1)")
    assert not Path("e.json").exists()


def _foreground_sigint() -> None:
    # A terminal's foreground job has SIGINT at its default; a test run started in the
    # background by a shell without job control inherits it ignored, and Python then keeps
    # it ignored (no KeyboardInterrupt), as it should for a background job.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_reaches_the_supervised_command_and_names_the_frame(user_model, tmp_path):
    # Item 20: SIGINT to the foreground group (what the terminal sends) during a hung call.
    process = subprocess.Popen([sys.executable, "-m", "dicc", *_argv("eval", user_model,
                                                                      "hang")],
                               cwd=tmp_path, start_new_session=True, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               preexec_fn=_foreground_sigint)
    try:
        deadline = time.monotonic() + 240
        while not (tmp_path / "hanging").exists() and time.monotonic() < deadline:
            assert process.poll() is None, process.communicate()
            time.sleep(0.2)
        os.killpg(process.pid, signal.SIGINT)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 130, err
    assert _one_line(err) == (
        f"dicc eval: interrupted during --model {MODULE}:make?mode=hang: its forward on "
        f"frame 1 ({user_model}::test/1)")
