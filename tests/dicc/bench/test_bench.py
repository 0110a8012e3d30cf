"""dicc bench: parsing, planning, a real (tiny) run, ratios and the Markdown section.

No timing assertions: latencies are only checked to be positive numbers.
"""

import json
import re
import shlex
from pathlib import Path

import pytest
import torch

from dicc.bench.measure import Task, build
from dicc.bench.report import BEGIN, END, markdown_section, ratios, text_report, update_markdown
from dicc.bench.run import (
    COMPILE_MODES,
    PRESETS,
    BenchConfig,
    BenchSize,
    _find_reference,
    parse_case,
    parse_size,
    plan,
    run_bench,
)
from dicc.cli import main
from dicc.errors import UsageError
from dicc.hub.checkpoint import pretrained_path, read_weights

TINY = "48x96:12"


def test_sizes_parse_and_bad_ones_name_the_format():
    assert parse_size("384x1280:192") == BenchSize(384, 1280, 192)
    assert parse_size("540x960/D=192") == BenchSize(540, 960, 192)
    for bad in ("384x1280", "axb:3", "0x96:12"):
        with pytest.raises(UsageError):
            parse_size(bad)


def test_cases_are_presets_or_registry_names_with_options():
    case = parse_case("dicc?chunk_size=16&compile=default")
    assert case.name == "dicc" and case.compile == "default"
    assert case.options == {"matching_mode": "chunked", "chunk_size": 16}
    assert parse_case("dicc-plain").options["matching_impl"] == "plain"
    # The variant is a preset like dicc (chunked), its registry name kept.
    lite = parse_case("dicc-lite")
    assert lite.name == "dicc-lite" and lite.options == {"matching_mode": "chunked"}
    assert parse_case("dicc-lite?matching_mode=parallel").options == {"matching_mode": "parallel"}
    assert parse_case("ssd?source=features").options == {"matching_mode": "chunked",
                                                         "source": "features"}
    with pytest.raises(UsageError, match="unknown bench case 'dic'"):
        parse_case("dic")
    with pytest.raises(UsageError, match="key=value"):
        parse_case("dicc?chunk_size")


def test_every_preset_is_a_spec_of_the_one_grammar(capsys):
    # Issue 35: a preset names a --model spec, name?options, and reads as that spec does.
    for label, spec in PRESETS.items():
        preset, plain = parse_case(label), parse_case(spec)
        assert (preset.name, preset.options, preset.engine) == \
            (plain.name, plain.options, plain.engine), label
    assert main(["bench", "--list"]) == 0
    assert "dicc                 dicc?matching_mode=chunked" in capsys.readouterr().out
    # `:` means package.module:factory, as everywhere: dicc has no factory chunk_size.
    with pytest.raises(UsageError, match="unknown bench case.*dicc has no callable chunk_size"):
        parse_case("dicc:chunk_size")
    with pytest.raises(UsageError, match="compile must be one of"):
        parse_case("dicc?compile=fast")


def test_plan_measures_references_first_and_classical_methods_once():
    config = BenchConfig(cases=("dicc", "sgbm", "ssd", "dicc-plain"), sizes=(TINY,),
                         precisions=("fp32", "bf16"))
    tasks = [(case.label, precision) for _, case, precision in plan(config)]
    assert tasks[0] == ("dicc-plain", "fp32")
    assert ("sgbm", "fp32") in tasks and ("sgbm", "bf16") not in tasks
    assert ("ssd", "bf16") not in tasks  # no weights: precision changes nothing
    assert ("dicc", "bf16") in tasks and ("dicc-plain", "bf16") in tasks
    limited = BenchConfig(cases=("dicc-plain?precision=fp32", "dicc"), sizes=(TINY,),
                          precisions=("fp32", "bf16"))
    assert [(c.name, p) for _, c, p in plan(limited)] == [
        ("dicc", "fp32"), ("dicc", "fp32"), ("dicc", "bf16")]
    with pytest.raises(UsageError, match="precision 'fp8'"):
        plan(BenchConfig(cases=("dicc?precision=fp8",), sizes=(TINY,)))
    with pytest.raises(UsageError, match="no option widths"):
        plan(BenchConfig(cases=("dicc?widths=3",), sizes=(TINY,)))


def _row(case, latency, peak=None, precision="fp32", size=TINY, **extra):
    parsed = parse_case(case)
    return {"case": case, "name": parsed.name, "options": parsed.options,
            "compile": parsed.compile, "size": size, "precision": precision,
            "latency_ms": latency, "peak_mib": peak, **extra}


def test_the_reference_is_the_plain_fp32_row_of_the_same_mode_and_chunk():
    rows = [_row("dicc-plain", 10), _row("dicc-plain?chunk_size=4", 12),
            _row("dicc-plain-parallel", 9), _row("dicc-plain", 8, precision="bf16")]
    assert _find_reference(_row("dicc?chunk_size=4", 3), rows)["case"] == "dicc-plain?chunk_size=4"
    assert _find_reference(_row("dicc", 3, precision="bf16"), rows)["case"] == "dicc-plain"
    assert _find_reference(_row("dicc-parallel", 3), rows)["case"] == "dicc-plain-parallel"
    assert _find_reference(_row("baseline3d", 3), rows) is None
    assert _find_reference(rows[0], rows) is None


def test_ratios_against_the_targets():
    peaks = [{"kernel": "conv", "precision": "fp32", "gflops_per_s": 100.0}]
    rows = [
        _row("dicc-plain", 600.0, 900.0),
        _row("dicc", 100.0, 100.0, matching_gflops=30.0, matching_ms=500.0),
        _row("baseline3d", 400.0, 2000.0),
        _row("sgbm", 20.0, 50.0),
    ]
    found = {r["key"]: r for r in ratios({"rows": rows, "peaks": peaks})}
    assert found["vs_baseline3d_speed"]["value"] == pytest.approx(4.0)
    assert not found["vs_baseline3d_speed"]["met"]
    assert found["vs_baseline3d_memory"]["value"] == pytest.approx(20.0)
    assert found["vs_baseline3d_memory"]["met"]
    assert found["vs_plain_speed"]["value"] == pytest.approx(6.0)
    assert found["matching_efficiency"]["value"] == pytest.approx(0.6)
    assert found["vs_sgbm3way_latency"]["value"] == pytest.approx(5.0)
    assert found["vs_sgbm3way_latency"]["met"] is None  # beside, no goal
    assert "vs_sgbm_latency" not in found  # no full-mode SGBM row


def test_the_sgbm_ratio_takes_the_fastest_accurate_path_against_each_mode():
    rows = [
        _row("dicc", 300.0),
        _row("dicc?engine=onnxruntime", 200.0),
        _row("dicc?engine=openvino", 100.0, precision="int8", delta_epe=0.2),  # not accurate
        _row("dicc?engine=onnxruntime", 150.0, precision="int8", delta_epe=0.04),
        _row("sgbm?mode=sgbm", 20.0),
        _row("sgbm", 8.0),
    ]
    found = {r["key"]: r for r in ratios({"rows": rows, "peaks": []})}
    full, three = found["vs_sgbm_latency"], found["vs_sgbm3way_latency"]
    assert full["value"] == pytest.approx(7.5) and full["met"]  # lower is better, goal 15
    assert full["precision"] == "int8" and "sgbm?mode=sgbm" in full["rows"]
    assert three["value"] == pytest.approx(150.0 / 8.0) and three["met"] is None
    slow = [_row("dicc", 400.0), _row("sgbm?mode=sgbm", 20.0)]
    assert not {r["key"]: r for r in ratios({"rows": slow, "peaks": []})}[
        "vs_sgbm_latency"]["met"]


def test_markdown_section_replaces_only_its_own_lines(tmp_path):
    document = {"rows": [_row("sgbm", 1.5, 10.0)], "peaks": [], "machine": {"cpu": "X"}}
    path = tmp_path / "benchmarks.md"
    head, tail = "# Benchmarks\n\nby the lead\n\n", "\n## rdsgen\n\nkept as is\n"
    path.write_text(head + f"{BEGIN}\nold table\n{END}" + tail)
    update_markdown(path, document)
    text = path.read_text()
    assert text.startswith(head) and text.endswith(tail)
    assert "old table" not in text and "| sgbm | 48x96:12 |" in text
    update_markdown(path, document)
    assert path.read_text() == text  # refreshing again changes nothing
    fresh = tmp_path / "new.md"
    update_markdown(fresh, document)
    assert fresh.read_text() == markdown_section(document) + "\n"
    plain = tmp_path / "plain.md"
    plain.write_text("# Notes\n")
    update_markdown(plain, document)
    assert plain.read_text().startswith("# Notes\n\n" + BEGIN)


@pytest.fixture(scope="module")
def tiny_run():
    config = BenchConfig(cases=("dicc", "dicc-plain", "ssd"), sizes=(TINY,), repeats=1,
                         warmup=0, threads=1, isolate=False, peak=False, quick=True)
    return run_bench(config)


def test_a_real_run_measures_every_case(tiny_run):
    rows = {r["case"]: r for r in tiny_run["rows"]}
    assert set(rows) == {"dicc", "dicc-plain", "ssd"}
    for row in rows.values():
        assert not row.get("error") and row["latency_ms"] > 0 and row["fps"] > 0
        assert row["peak_mib"] is None  # in-process on the CPU: no honest RSS peak
    plain, fast = rows["dicc-plain"], rows["dicc"]
    assert fast["reference"] == "dicc-plain" and fast["speedup_vs_reference"] > 0
    assert fast["max_disp_diff_px"] < 1e-3
    assert plain["params"] == fast["params"] == 1_407_330  # the default, lite Matching Net
    # Its plain path on a 16 x 32 grid, 4 shifts: 74,304 multiply-adds per cell (the layer by
    # layer sum of test_lite_matching.py, 37,440, and the first conv at full width, 36,864).
    assert plain["matching_gflops"] == pytest.approx(2 * 74_304 * 16 * 32 * 4 / 1e9)
    assert fast["matching_gflops"] < plain["matching_gflops"]
    assert "dicc-plain" in text_report(tiny_run)


def test_cli_runs_isolated_and_writes_json_and_markdown(tmp_path, capsys):
    out, md = tmp_path / "bench.json", tmp_path / "benchmarks.md"
    argv = ["bench", "--quick", "--models", "sgbm", "--sizes", TINY, "--threads", "1",
            "--json", str(out), "--markdown", str(md)]
    assert main(argv) == 0
    document = json.loads(out.read_text())
    (row,) = document["rows"]
    assert row["case"] == "sgbm" and row["peak_mib"] >= row["baseline_mib"] > 0
    assert {p["precision"] for p in document["peaks"]} == {"fp32"}
    assert all(p["gflops_per_s"] > 0 for p in document["peaks"])
    assert document["command"].startswith("dicc bench --models sgbm")
    assert BEGIN in md.read_text() and "sgbm" in capsys.readouterr().out
    # --resume keeps the row it already has instead of measuring again.
    assert main([*argv, "--resume"]) == 0
    assert json.loads(out.read_text())["rows"] == [row]
    # A resumed command with another size adds its rows and keeps the earlier ones.
    other = ["bench", "--quick", "--models", "sgbm", "--sizes", "32x64:8", "--threads", "1",
             "--json", str(out), "--markdown", str(md), "--resume"]
    assert main(other) == 0
    document = json.loads(out.read_text())
    assert [r["size"] for r in document["rows"]] == [TINY, "32x64:8"]
    assert document["rows"][0] == row and len(document["commands"]) == 2
    assert "32x64:8" in md.read_text() and TINY in md.read_text()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--sizes", "96x192"], "is not HxW:D"),
        (["--models", "dicc2"], "unknown bench case"),
        (["--device", "cuda"], "torch sees no CUDA GPU; use --device cpu"),
        (["--repeats", "0"], "--repeats must be at least 1"),
    ],
)
def test_usage_errors_exit_2(argv, message, capsys):
    assert main(["bench", "--no-peak", *argv]) == 2
    assert message in capsys.readouterr().err


def test_a_binary_markdown_file_is_refused_before_any_row(tmp_path, capsys):
    binary = tmp_path / "notes.md"
    binary.write_bytes(b"# x\n\xdc\xff\x00 binary")
    assert main(["bench", "--no-peak", "--no-flops", "--in-process", "--models", "ssd",
                 "--sizes", "48x96:12", "--repeats", "1", "--markdown", str(binary)]) == 2
    err = capsys.readouterr().err  # was: UnicodeDecodeError after the rows were measured
    assert err.count("\n") == 1 and "is not a UTF-8 text file (byte 0xdc at offset 4)" in err
    assert binary.read_bytes() == b"# x\n\xdc\xff\x00 binary"


USER_NET = """
import torch


class Constant(torch.nn.Module):
    def __init__(self, max_disp):
        super().__init__()
        self.max_disp = max_disp
        self.scale = torch.nn.Parameter(torch.ones(()))

    def forward(self, left, right):
        return self.scale * (left + right).mean(1) * self.max_disp


def make(max_disp=192):
    return Constant(max_disp)
"""


def test_a_user_network_is_benched_in_its_own_process_like_any_case(tmp_path, monkeypatch):
    (tmp_path / "user_bench_net.py").write_text(USER_NET)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--models", "user_bench_net:make", "sgbm", "--sizes",
                 TINY, "--threads", "1", "--no-peak", "--json", str(out)]) == 0
    rows = {r["case"]: r for r in json.loads(out.read_text())["rows"]}
    user = rows["user_bench_net:make"]
    assert not user.get("error") and user["latency_ms"] > 0 and user["params"] == 1
    assert user["peak_mib"] >= user["baseline_mib"] > 0  # measured in a fresh process


def test_a_disparity_off_the_one_third_grid_is_rounded_up_as_in_eval(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--models", "dicc", "--sizes", "48x96:10", "--in-process",
                 "--no-peak", "--no-flops", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert not row.get("error") and row["searched_disp"] == 12 and row["max_disp"] == 10


def test_every_case_of_the_gpu_script_parses():
    # The GPU machine is lent by chance: a case the script names wrongly would only fail
    # there, after minutes of a scarce device.
    script = (Path(__file__).parents[3] / "benchmarks" / "gpu.sh").read_text()
    lists = re.findall(r"--models (.*?) --json", script.replace("\\\n", " "), re.S)
    assert len(lists) == 2
    cases = [c for part in lists for c in shlex.split(part)]
    assert "dicc-user" in cases and any(c.startswith("dicc-unet") for c in cases)
    for case in cases:
        for mode in COMPILE_MODES:
            parse_case(case.replace("$COMPILE", mode))


def test_checkpoint_weights_go_to_the_cases_whose_architecture_they_fit():
    # dicc-rds holds the U-Net: the default dicc (lite) keeps seed-0 weights, and says so.
    stem = str(pretrained_path("dicc-rds"))
    task = {"height": 48, "width": 96, "max_disp": 24, "checkpoint": stem}
    unet, _, weights = build(Task("dicc-unet", "dicc-unet", {}, **task), torch.device("cpu"))
    assert weights == stem
    shipped = read_weights(stem)
    assert all(torch.equal(v, shipped[k]) for k, v in unet.model.state_dict().items())
    _, _, weights = build(Task("dicc", "dicc", {}, **task), torch.device("cpu"))
    assert weights == "seed 0"
