"""benchmarks/compare_evals.py: paired tables from dicc eval JSON files."""

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[2] / "benchmarks" / "compare_evals.py"
spec = importlib.util.spec_from_file_location("compare_evals", SCRIPT)
compare_evals = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_evals)


def result(epes, frames=None):
    frames = frames or [f"f{i}" for i in range(len(epes))]
    return {"per_image": [{"frame": f, "pixels": {"all": 100},
                           "metrics": {"all": {"epe": e, "bad_3": 10 * e}}}
                          for f, e in zip(frames, epes, strict=True)]}


def write(tmp_path, name, data):
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(data))
    return str(path)


def test_a_clearly_worse_model_is_named_and_the_same_one_is_not(tmp_path, capsys):
    good = [0.5 + 0.01 * i for i in range(12)]
    base = write(tmp_path, "base", result(good))
    worse = write(tmp_path, "worse", result([e + 1.0 for e in good]))
    same = write(tmp_path, "same", result(good))
    assert compare_evals.main([base, worse, same, "--metrics", "epe", "bad_3"]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert rows[0].startswith("12 frames")
    assert "| worse |" in rows[4] and "base better" in rows[4]
    assert "| same |" in rows[5] and "no difference" in rows[5]


def test_other_frames_or_a_foreign_file_exit_2(tmp_path, capsys):
    base = write(tmp_path, "base", result([1.0, 2.0]))
    other = write(tmp_path, "other", result([1.0, 2.0], frames=["x", "y"]))
    with pytest.raises(SystemExit) as stop:
        compare_evals.main([base, other])
    assert stop.value.code == 2 and "other frames" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        compare_evals.main([base, write(tmp_path, "foreign", {"rows": []})])
    assert stop.value.code == 2 and "not a readable dicc eval" in capsys.readouterr().err


def test_frames_compares_the_first_frames_of_longer_files(tmp_path, capsys):
    epes = [0.5 + 0.01 * i for i in range(12)]
    longer = write(tmp_path, "longer", result(epes + [9.0, 9.0, 9.0]))
    shorter = write(tmp_path, "shorter", result(epes))
    with pytest.raises(SystemExit) as stop:
        compare_evals.main([longer, shorter])
    assert stop.value.code == 2 and "other frames" in capsys.readouterr().err
    assert compare_evals.main([longer, shorter, "--frames", "12", "--metrics", "epe"]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert rows[0].startswith("12 frames") and "no difference" in rows[4]
    # The pooled EPE of the first 12 frames, not of all 15.
    assert f"| longer | {sum(epes) / 12:.3f} [" in rows[3]
    with pytest.raises(SystemExit) as stop:
        compare_evals.main([longer, shorter, "--frames", "13"])
    assert stop.value.code == 2 and "fewer than --frames 13" in capsys.readouterr().err


def with_photometric(data, l1s):
    """`data` with a photometric error per frame (100 scored pixels each)."""
    rows = [{**row, "photometric": {"l1": e, "ssim_l1": e / 100, "in_view": 0.9, "pixels": 100}}
            for row, e in zip(data["per_image"], l1s, strict=True)]
    return {**data, "per_image": rows}


def test_the_photometric_error_compares_without_ground_truth(tmp_path, capsys):
    l1s = [5.0 + 0.1 * i for i in range(12)]
    base = write(tmp_path, "base", with_photometric(result([1.0] * 12), l1s))
    worse = write(tmp_path, "worse", with_photometric(result([1.0] * 12), [e + 2 for e in l1s]))
    args = [base, worse, "--region", "photometric", "--metrics", "l1", "ssim_l1"]
    assert compare_evals.main(args) == 0
    rows = capsys.readouterr().out.splitlines()
    assert "region photometric" in rows[0]
    assert f"| base | {sum(l1s) / 12:.2f} [" in rows[3] and "base better" in rows[4]
    with pytest.raises(SystemExit) as stop:  # a fraction of pixels is no error to compare
        compare_evals.main([base, worse, "--region", "photometric", "--metrics", "in_view"])
    assert stop.value.code == 2 and "compares l1 and ssim_l1" in capsys.readouterr().err
    older = write(tmp_path, "older", result([1.0] * 12))
    with pytest.raises(SystemExit) as stop:
        compare_evals.main([base, older, "--region", "photometric", "--metrics", "l1"])
    assert stop.value.code == 2 and "run dicc eval again" in capsys.readouterr().err
