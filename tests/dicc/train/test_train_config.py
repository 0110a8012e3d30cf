"""TrainConfig: files, overrides, types, validation, and the command line's precedence."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from dicc.cli import train as train_cli
from dicc.cli.train import resolve
from dicc.errors import UsageError
from dicc.train.config import (
    TrainConfig,
    apply,
    for_resume,
    load,
    parse_overrides,
    read_file,
    to_toml,
)
from dicc.train.session import prepare_folder


def _args(*argv: str):
    parser = argparse.ArgumentParser()
    train_cli.register(parser.add_subparsers(), "train")
    return parser.parse_args(["train", *argv])


def test_toml_round_trip_keeps_every_field(tmp_path):
    cfg = TrainConfig(data="rds.h5", model="baseline3d", model_options={"channels": 8},
                      crop=(48, 96), lr=3e-4, augment=False, schedule="cosine", time_limit=2.5)
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg))
    assert load(path) == cfg


def test_config_file_then_flags_then_set(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('data = "a.h5"\nlr = 0.01\nbatch_size = 2\nsteps = 7\n[model_options]\nk = 1\n')
    cfg = resolve(_args("--config", str(path), "--lr", "0.002", "--crop", "24", "48",
                        "--set", "lr=5e-4", "--set", "model_options.j=true", "--no-augment"))
    assert (cfg.data, cfg.batch_size, cfg.steps) == ("a.h5", 2, 7)  # from the file
    assert cfg.crop == (24, 48) and cfg.augment is False  # from flags
    assert cfg.lr == 5e-4  # --set beats --lr
    assert cfg.model_options == {"k": 1, "j": True}


def test_set_parses_toml_values_and_falls_back_to_text():
    assert parse_overrides(["lr=3e-4", "crop=[96, 192]", "augment=false", "model=dicc-warp"]) == {
        "lr": 3e-4, "crop": [96, 192], "augment": False, "model": "dicc-warp"}
    with pytest.raises(UsageError, match="KEY=VALUE"):
        parse_overrides(["lr"])


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"lr_rate": 1.0}, "unknown setting 'lr_rate'"),
        ({"batch_size": 2.5}, "batch_size expects an integer"),
        ({"crop": [1, 2, 3]}, "crop expects 2 values"),
        ({"augment": "maybe"}, "augment expects true or false"),
        ({"lr.x": 1}, "lr is not a table"),
    ],
)
def test_bad_values_name_the_field(values, message):
    with pytest.raises(UsageError, match=message):
        apply(TrainConfig(), values, "test")


def test_unknown_setting_suggests_the_close_one():
    with pytest.raises(UsageError, match="did you mean eval_interval"):
        apply(TrainConfig(), {"eval_intervall": 3}, "x")


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"data": ""}, "no training data"),
        ({"steps": 0, "epochs": 0}, "no length"),
        ({"schedule": "step"}, "lr_step"),
        ({"schedule": "linear"}, "unknown schedule"),
        ({"lr": 0.0}, "lr must be"),
        ({"batch_size": 0}, "batch_size must be positive"),
        ({"precision": "int8"}, "unknown precision"),
        ({"device": "tpu"}, "unknown device"),
        ({"warmup": -1}, "warmup must be >= 0"),
    ],
)
def test_validate_refuses_what_cannot_work(changes, message):
    cfg = dataclasses.replace(TrainConfig(data="x.h5"), **changes)
    with pytest.raises(UsageError, match=message):
        cfg.validate()


def test_yaml_loads_or_says_how_to(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("lr: 0.5\ncrop: [12, 24]\n")
    try:
        import yaml  # noqa: F401
    except ImportError:
        with pytest.raises(UsageError, match="PyYAML"):
            read_file(path)
    else:
        assert load(path).crop == (12, 24)


def test_bad_files_are_usage_errors(tmp_path):
    broken = tmp_path / "c.toml"
    broken.write_text("lr = = 1")
    with pytest.raises(UsageError, match="not valid toml"):
        read_file(broken)
    with pytest.raises(UsageError, match="cannot read"):
        read_file(tmp_path / "missing.toml")
    (tmp_path / "c.ini").write_text("lr = 1")
    with pytest.raises(UsageError, match="unknown format"):
        read_file(tmp_path / "c.ini")


def test_resume_takes_the_runs_config_and_resets_session_settings(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    saved = TrainConfig(data="a.h5", lr=0.02, stop_after=3, time_limit=1.0, out=str(run))
    (run / "config.toml").write_text(to_toml(saved))
    cfg = resolve(_args("--resume", str(run), "--steps", "50"))
    assert cfg.lr == 0.02 and cfg.steps == 50 and cfg.resume == str(run)
    assert cfg.stop_after == 0 and cfg.time_limit == 0
    with pytest.raises(UsageError, match="drop --config"):
        resolve(_args("--resume", str(run), "--config", "x.toml"))
    with pytest.raises(UsageError, match="no config.toml"):
        for_resume(tmp_path)


def test_resume_of_a_run_that_left_no_checkpoint_says_to_start_it_again(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text('{"step": 10, "kind": "train"}\n')
    cfg = TrainConfig(data="a.h5", out=str(run), resume=str(run))
    with pytest.raises(UsageError, match="stopped before its first checkpoint"):
        prepare_folder(cfg, is_main=True)
    (run / "metrics.jsonl").unlink()  # not a run folder at all: the checkpoint module says so
    with pytest.raises(UsageError, match="no resume state"):
        prepare_folder(cfg, is_main=True)


def test_max_disp_not_set_is_none_and_round_trips_through_toml(tmp_path):
    config = TrainConfig(data="rds.h5")
    path = tmp_path / "c.toml"
    path.write_text(to_toml(config))
    assert config.max_disp is None and "max_disp" not in path.read_text()
    assert load(path) == config
    assert apply(config, {"max_disp": 24}, "test").max_disp == 24
    with pytest.raises(UsageError, match="max_disp must be positive, got 0: leave it out"):
        TrainConfig(data="rds.h5", max_disp=0).validate()
