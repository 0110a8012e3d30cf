"""benchmarks/zoo/training_table.py: a row per shipped zoo checkpoint and seed record, and the
spread of the architectures trained with more than one seed (finished runs only)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from dicc.hub.checkpoint import pretrained_path, read_sidecar

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "zoo" / "training_table.py"
spec = importlib.util.spec_from_file_location("training_table", SCRIPT)
table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(table)


@pytest.fixture(autouse=True)
def no_seed_records(tmp_path, monkeypatch):
    """benchmarks/zoo/seeds/ emptied: the tests give their own records (the shipped ones would
    count first, a seed named twice counts once)."""
    monkeypatch.setattr(table, "SEEDS", tmp_path / "seeds")


def _seed_record(tmp_path: Path, seed: int, epe: float, bad3: float, step: int = 3000) -> Path:
    sidecar = read_sidecar(pretrained_path("zoo-dispnetc"))
    sidecar["config"] = {**sidecar["config"], "seed": seed}
    sidecar["step"] = step
    sidecar["val_curve"] = [*sidecar["val_curve"][:-1],
                            {"step": step, "train_minutes": 9.0, "epe": epe, "bad_3": bad3}]
    path = tmp_path / f"zoo-dispnetc-seed{seed}.json"
    path.write_text(json.dumps(sidecar))
    return path


def test_a_second_seed_gets_its_row_and_the_spread(tmp_path, capsys):
    shipped = read_sidecar(pretrained_path("zoo-dispnetc"))["val_curve"][-1]
    assert table.main([str(_seed_record(tmp_path, 1, 7.0, 40.0))]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ")]
    assert any(row.startswith(f"| {tmp_path}/zoo-dispnetc-seed1.json | 2,656,518 | 3000 |")
               for row in rows), out
    spread = next(row for row in rows if row.startswith("| dispnetc |"))
    assert spread == (f"| dispnetc | 0, 1 | {shipped['epe']:.2f}, 7.00 | "
                      f"{abs(shipped['epe'] - 7.0):.2f} | {shipped['bad_3']:.1f}, 40.0 | "
                      f"{abs(shipped['bad_3'] - 40.0):.1f} |")
    # Only architectures with two finished seeds have a spread.
    assert not any(row.startswith("| gwcnet |") for row in rows)


def test_each_row_names_the_torch_kernels_its_minutes_were_measured_with(tmp_path, capsys):
    record = _seed_record(tmp_path, 1, 7.0, 40.0)
    sidecar = json.loads(record.read_text())
    sidecar["device"] = "AMD EPYC CPU, 2 threads, avx2 avx512f (torch kernels AVX512), torch 2.13"
    record.write_text(json.dumps(sidecar))
    assert table.main([str(record)]) == 0
    rows = {row.split(" | ")[0]: row.split(" | ") for row in capsys.readouterr().out.splitlines()}
    assert rows[f"| {record}"][5] == "AVX512"
    shipped = read_sidecar(pretrained_path("zoo-dispnetc"))["device"]
    assert rows["| zoo-dispnetc"][5] in shipped and rows["| zoo-dispnetc"][5] != "–"


def test_an_unfinished_run_has_a_row_and_no_spread(tmp_path, capsys):
    assert table.main([str(_seed_record(tmp_path, 1, 7.0, 40.0, step=1200))]) == 0
    out = capsys.readouterr().out
    assert "| 1200 |" in out and "| dispnetc |" not in out


def test_a_record_in_the_seeds_folder_gets_its_row_by_its_name(tmp_path, capsys):
    table.SEEDS.mkdir()
    _seed_record(tmp_path, 2, 7.5, 41.0).rename(table.SEEDS / "zoo-dispnetc-seed2.json")
    assert table.main([]) == 0
    out = capsys.readouterr().out
    assert "| zoo-dispnetc-seed2 | 2,656,518 | 3000 |" in out and "| dispnetc | 0, 2 |" in out


def test_a_path_that_is_no_run_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        table.main([str(tmp_path / "nothing")])
    assert exit_info.value.code == 2
    assert "neither a dicc train run folder" in capsys.readouterr().err
