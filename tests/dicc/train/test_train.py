"""`dicc train` on tiny RDS files: the loop, resume, fine-tuning, divergence, bad input."""

from __future__ import annotations

import dataclasses
import math
import shutil

import pytest
import torch

import dicc
from dicc import devices
from dicc.errors import UsageError
from dicc.hub import checkpoint
from dicc.train import loop as trainer
from dicc.train.config import TrainConfig, for_resume, load
from dicc.train.loop import TrainingDiverged
from dicc.train.run import train
from dicc.train.run_log import read_log
from dicc.train.session import STATE_NAME


@pytest.fixture
def cfg(tmp_path, rds_file) -> TrainConfig:
    """Four steps of DICC on 48x48 crops of 4 frames, evaluated on one test frame."""
    return TrainConfig(
        model="dicc", data=str(rds_file), out=str(tmp_path / "run"), steps=4, batch_size=2,
        crop=(48, 48), eval_interval=2, eval_frames=1, log_interval=1, progress=False,
        deterministic=True,
    )


def _weights(path) -> dict[str, torch.Tensor]:
    return checkpoint.read_weights(path)


def test_loop_runs_logs_and_checkpoints(cfg, tmp_path):
    result = train(cfg)
    run = tmp_path / "run"
    assert result.status == "done" and result.step == 4 and result.samples_per_s > 0
    log = read_log(run / "metrics.jsonl")
    losses = [e["loss"] for e in log if e["kind"] == "train"]
    assert len(losses) == 4 and all(math.isfinite(x) and x > 0 for x in losses)
    assert {"loss_coarse", "loss_refine", "epe", "lr", "samples_per_s"} <= set(log[0])
    assert [e["step"] for e in log if e["kind"] == "val"] == [2, 4]
    assert result.best["step"] in (2, 4) and math.isfinite(result.metrics["bad_3"])
    assert load(run / "config.toml").max_disp == 12  # resolved from the RDS file
    info = checkpoint.read_sidecar(run / "last")
    assert info["step"] == 4 and info["dataset"]["samples"] == 4 and info["config"]["lr"] == 1e-3
    assert checkpoint.read_sidecar(run / "best")["step"] == result.best["step"]
    assert dicc.load_checkpoint(run / "last").config.max_disp == 12
    # The sidecar carries the learning curve: one point per validation, as logged.
    vals = [e for e in log if e["kind"] == "val"]
    assert [p["step"] for p in info["val_curve"]] == [2, 4]
    assert [p["epe"] for p in info["val_curve"]] == pytest.approx([e["epe"] for e in vals])
    assert {"bad_1", "bad_3", "train_minutes"} <= set(info["val_curve"][0])
    # ... and where it trained, read from this machine.
    assert info["device"] == f"{devices.describe(torch.device('cpu'))}, fp32"
    assert any((run / "tensorboard").iterdir())
    # The weights moved: training did something.
    fresh = dicc.build_model("dicc", max_disp=12).state_dict()
    last = _weights(run / "last")
    assert any(not torch.equal(fresh[k], last[k]) for k in fresh)


def test_resume_matches_an_uninterrupted_run_bit_for_bit(cfg, tmp_path):
    # Two batches per epoch: the split at step 3 falls inside the second epoch.
    whole = train(dataclasses.replace(cfg, out=str(tmp_path / "whole"), steps=4))
    assert whole.step == 4
    part = train(dataclasses.replace(cfg, out=str(tmp_path / "split"), steps=4, stop_after=3))
    assert part.status == "stopped" and part.step == 3
    halfway = _weights(tmp_path / "split" / "last")
    resumed = train(for_resume(tmp_path / "split"))
    assert resumed.status == "done" and resumed.step == 4
    a, b = _weights(tmp_path / "whole" / "last"), _weights(tmp_path / "split" / "last")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # Control: the remaining step did change the weights, so equality is not trivial.
    assert any(not torch.equal(a[k], halfway[k]) for k in a)
    log = read_log(tmp_path / "split" / "metrics.jsonl")
    assert [e["step"] for e in log if e["kind"] == "train"] == [1, 2, 3, 4]
    # The learning curve continues across the resume instead of restarting.
    curves = [checkpoint.read_sidecar(tmp_path / run / "last")["val_curve"]
              for run in ("whole", "split")]
    assert [p["step"] for p in curves[1]] == [2, 4]
    assert [p["epe"] for p in curves[1]] == [p["epe"] for p in curves[0]]


def test_a_run_resumed_on_another_machine_records_both(cfg, tmp_path, monkeypatch):
    train(dataclasses.replace(cfg, stop_after=3))
    first = checkpoint.read_sidecar(tmp_path / "run" / "last")["device"]
    monkeypatch.setattr(trainer, "describe", lambda device: "Other CPU, 16 threads")
    train(for_resume(tmp_path / "run"))
    device = checkpoint.read_sidecar(tmp_path / "run" / "last")["device"]
    assert device == f"steps 0-3: {first}; steps 3-4: Other CPU, 16 threads, fp32"


def test_a_run_begun_before_devices_were_recorded_says_so(cfg, tmp_path, monkeypatch):
    train(dataclasses.replace(cfg, stop_after=3))
    state_file = tmp_path / "run" / STATE_NAME
    state = checkpoint.load_state(state_file)
    del state["devices"]  # as dicc 0.1 wrote it
    checkpoint.save_state(state_file, state)
    train(for_resume(tmp_path / "run"))
    device = checkpoint.read_sidecar(tmp_path / "run" / "last")["device"]
    here = f"{devices.describe(torch.device('cpu'))}, fp32"
    assert device == f"steps 0-3: not recorded; steps 3-4: {here}"


def test_fine_tune_starts_from_the_init_weights(cfg, tmp_path):
    source = dicc.build_model("dicc", max_disp=12)
    checkpoint.save_checkpoint(source, tmp_path / "pre")
    tuned = dataclasses.replace(cfg, init=str(tmp_path / "pre"), steps=1, lr=1e-12,
                                val_data="none", seed=99)
    train(tuned)
    after = _weights(tmp_path / "run" / "last")
    for key, value in source.state_dict().items():
        if value.is_floating_point() and "running" not in key:
            torch.testing.assert_close(after[key], value, atol=1e-6, rtol=0)
    assert checkpoint.read_sidecar(tmp_path / "run" / "last")["config"]["init"].endswith("pre")


def test_a_fine_tune_records_the_run_its_weights_came_from(cfg, tmp_path):
    base = train(dataclasses.replace(cfg, out=str(tmp_path / "base"), steps=2, val_data="none"))
    assert base.step == 2
    made = checkpoint.read_sidecar(tmp_path / "base" / "last")
    tuned = dataclasses.replace(cfg, init=str(tmp_path / "base"), steps=2, stop_after=1,
                                val_data="none")
    train(tuned)
    record = checkpoint.read_sidecar(tmp_path / "run" / "last")["init_from"]
    assert record["id"] == made["id"] and record["command"] == made["command"]
    assert record["total_steps"] == 2 and record["train_minutes"] == made["train_minutes"]
    assert record["dataset"] == made["dataset"] and record["device"] == made["device"]
    assert "init_from" not in made  # a run from fresh weights has none
    # Kept by a resume even when the base is gone: read once, at the start.
    for path in (tmp_path / "base").iterdir():
        if path.is_file():
            path.unlink()
    train(for_resume(tmp_path / "run"))
    assert checkpoint.read_sidecar(tmp_path / "run" / "last")["init_from"] == record


def test_a_resumed_fine_tune_from_before_the_record_reads_its_base(cfg, tmp_path):
    checkpoint.save_checkpoint(dicc.build_model("dicc", max_disp=12), tmp_path / "pre",
                               extra={"command": "dicc train --model dicc", "train_minutes": 3.0})
    train(dataclasses.replace(cfg, init=str(tmp_path / "pre"), stop_after=1, val_data="none"))
    state_file = tmp_path / "run" / STATE_NAME
    state = checkpoint.load_state(state_file)
    del state["init_from"]  # as runs wrote it before they kept the record
    checkpoint.save_state(state_file, state)
    train(for_resume(tmp_path / "run"))
    record = checkpoint.read_sidecar(tmp_path / "run" / "last")["init_from"]
    assert record["command"] == "dicc train --model dicc" and record["train_minutes"] == 3.0


def test_init_from_another_architecture_is_refused(cfg, tmp_path, capsys):
    checkpoint.save_checkpoint(dicc.build_model("baseline3d", max_disp=12), tmp_path / "b3d")
    with pytest.raises(UsageError, match=r"\(baseline3d\) does not fit model dicc: .*matching\."):
        train(dataclasses.replace(cfg, init=str(tmp_path / "b3d")))


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(cfg, tmp_path, monkeypatch):
    real = trainer.disparity_loss
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        loss, parts = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] > 3:  # the fourth step diverges
            parts = {**parts, "loss": float("nan")}
            loss = loss * float("nan")
        return loss, parts

    monkeypatch.setattr(trainer, "disparity_loss", poisoned)
    with pytest.raises(TrainingDiverged) as err:
        train(dataclasses.replace(cfg, steps=6))
    message = str(err.value)
    assert "loss became nan at step 3" in message and "step 2" in message and "\n" not in message
    last = tmp_path / "run" / "last"
    assert checkpoint.read_sidecar(last)["step"] == 2
    assert all(torch.isfinite(v).all() for v in _weights(last).values() if v.is_floating_point())
    assert checkpoint.load_state(tmp_path / "run" / "last.state.pt")["step"] == 2


def test_an_existing_run_is_never_overwritten(cfg):
    train(dataclasses.replace(cfg, steps=1, val_data="none"))
    with pytest.raises(UsageError, match="already holds a run; continue it with --resume"):
        train(cfg)


def test_ssd_has_nothing_to_train(cfg):
    with pytest.raises(UsageError, match="no learnable parameters"):
        train(dataclasses.replace(cfg, model="ssd"))


def test_fp16_on_the_cpu_is_refused(cfg):
    with pytest.raises(UsageError, match="fp16 needs a CUDA device"):
        train(dataclasses.replace(cfg, precision="fp16", device="cpu"))


def test_bf16_on_a_cpu_without_bf16_convolutions_is_refused(cfg, monkeypatch):
    monkeypatch.setattr(devices, "cpu_bf16_supported", lambda: False)
    with pytest.raises(UsageError, match="bf16 needs a CPU with AVX-512.*use fp32"):
        train(dataclasses.replace(cfg, precision="bf16", device="cpu"))


def test_bf16_autocast_trains_with_finite_loss(cfg, tmp_path, cpu_bf16):
    result = train(dataclasses.replace(cfg, precision="bf16", steps=2, val_data="none"))
    losses = [e["loss"] for e in read_log(tmp_path / "run" / "metrics.jsonl")
              if e["kind"] == "train"]
    assert result.step == 2 and all(math.isfinite(x) for x in losses)


def test_regression_model_trains_too(cfg, tmp_path):
    result = train(dataclasses.replace(cfg, model="regression", crop=(64, 64), steps=2,
                                       eval_interval=0))
    assert result.step == 2 and math.isfinite(result.metrics["epe"])
    assert checkpoint.read_sidecar(tmp_path / "run" / "best")["model"] == "regression"


def _cli(argv: list[str]) -> int:
    from dicc.cli import main

    return main(["train", *argv])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--model", "nope"], "unknown model 'nope'"),
        (["--data", "nope.h5"], "missing file nope.h5"),
        (["--data", "kitti2099:/x"], "unknown dataset spec"),
        (["--crop", "500", "500"], "crop 500x500 is larger than the training frames (64x96)"),
        (["--batch-size", "64"], "cannot fill one batch"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(cfg, tmp_path, capsys, argv, message):
    base = ["--data", cfg.data, "--out", str(tmp_path / "r"), "--steps", "1", "--crop", "48", "48",
            "--set", "progress=false"]
    assert _cli(base + argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_unwritable_run_folder_is_one_line_and_exit_2(cfg, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = _cli(["--data", cfg.data, "--out", str(blocker / "run"), "--steps", "1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "cannot write" in err and len(err.splitlines()) == 1, err


def test_cli_resume_continues_the_run(cfg, tmp_path, capsys):
    argv = ["--data", cfg.data, "--out", str(tmp_path / "r"), "--crop", "48", "48",
            "--batch-size", "2", "--steps", "3", "--eval-interval", "0", "--eval-frames", "1",
            "--stop-after", "2", "--set", "progress=false"]
    assert _cli(argv) == 0
    assert "continue with: dicc train --resume" in capsys.readouterr().out
    assert _cli(["--resume", str(tmp_path / "r")]) == 0
    assert checkpoint.read_sidecar(tmp_path / "r" / "last")["step"] == 3


def test_a_run_folder_holding_its_data_or_its_init_is_refused_before_any_step(
        cfg, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    data = run / "data.h5"
    shutil.copy(cfg.data, data)
    checkpoint.save_checkpoint(dicc.build_model("dicc", max_disp=12), run / "start")
    base = ["--out", str(run), "--steps", "1", "--crop", "48", "48", "--set", "progress=false"]
    for argv, words in (
            (["--data", str(data)], f"--out {run} holds {data}, an input (--data)"),
            (["--data", cfg.data, "--init", str(run / "start")],
             f"--out {run} holds {run / 'start.safetensors'}, an input (--init)")):
        assert _cli(base + argv) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err
    assert sorted(p.name for p in run.iterdir()) == ["data.h5", "start.json",
                                                     "start.safetensors"]


def test_a_3d_network_trains_channels_last_and_resumes_bit_for_bit(cfg, tmp_path):
    cfg = dataclasses.replace(cfg, model="baseline3d", steps=2, eval_interval=0)
    whole = train(dataclasses.replace(cfg, out=str(tmp_path / "whole")))
    part = train(dataclasses.replace(cfg, out=str(tmp_path / "split"), stop_after=1))
    assert whole.step == 2 and part.status == "stopped"
    train(for_resume(tmp_path / "split"))
    a, b = _weights(tmp_path / "whole" / "last"), _weights(tmp_path / "split" / "last")
    assert all(torch.equal(a[k], b[k]) for k in a)
    # The checkpoint loads into a network as built (contiguous weights).
    model = dicc.load_checkpoint(tmp_path / "whole" / "last")
    assert all(p.is_contiguous() for p in model.parameters())
