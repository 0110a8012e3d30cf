"""dicc bench: engine cases (dicc.hub.engines), the user-facing row, the output difference and
the accuracy columns against the plain fp32 reference."""

import numpy as np
import pytest

from dicc.bench.report import rows_table
from dicc.bench.run import BenchConfig, _compare, parse_case, plan, run_bench
from dicc.errors import UsageError

TINY = "48x96:12"


def test_engine_cases_parse_with_their_own_precisions():
    case = parse_case("dicc?engine=openvino&precision=fp32+bf16+int8")
    assert (case.name, case.engine) == ("dicc", "openvino")
    assert case.precisions == ("fp32", "bf16", "int8")
    assert case.cpu_only and "engine" not in case.options
    user = parse_case("dicc-user")
    assert user.engine == "torch" and not user.cpu_only
    for text, message in [("dicc?engine=tensorrt", "unknown engine 'tensorrt'"),
                          ("dicc?engine=onnxruntime&precision=bf16", "runs fp32, int8"),
                          ("sgbm?engine=torch", "not a torch network"),
                          ("dicc?engine=torch&compile=default", "pick one")]:
        with pytest.raises(UsageError, match=message):
            parse_case(text)


def test_an_engine_runs_the_asked_precisions_it_has_and_is_never_the_reference():
    config = BenchConfig(cases=("dicc?engine=onnxruntime", "dicc-plain?engine=torch",
                                "dicc-plain"), sizes=(TINY,), precisions=("fp32", "bf16"))
    tasks = [(case.label, precision) for _, case, precision in plan(config)]
    assert tasks[0] == ("dicc-plain", "fp32")  # an engine's plain model is not the reference
    assert ("dicc?engine=onnxruntime", "fp32") in tasks
    assert ("dicc?engine=onnxruntime", "bf16") not in tasks
    int8 = BenchConfig(cases=("dicc?engine=onnxruntime&precision=int8",), sizes=(TINY,))
    assert [p for _, _, p in plan(int8)] == ["int8"]
    with pytest.raises(UsageError, match="--accuracy must be at least 1"):
        run_bench(BenchConfig(cases=("ssd",), sizes=(TINY,), accuracy_frames=0, peak=False))


def test_compare_gives_max_and_mean_differences_and_the_accuracy_change(tmp_path):
    reference = {"case": "dicc-plain", "name": "dicc", "size": TINY, "precision": "fp32",
                 "compile": "", "engine": "", "options": {"matching_impl": "plain"},
                 "latency_ms": 20.0, "epe": 1.0, "bad_3": 5.0}
    row = {**reference, "case": "dicc?engine=openvino", "engine": "openvino", "options": {},
           "precision": "int8", "latency_ms": 10.0, "epe": 1.25, "bad_3": 4.5}
    np.save(tmp_path / "disp-0.npy", np.zeros((2, 2), np.float32))
    np.save(tmp_path / "disp-1.npy", np.array([[0, 0], [0, 2]], np.float32))
    _compare(row, 1, [reference], str(tmp_path))
    assert row["reference"] == "dicc-plain" and row["speedup_vs_reference"] == 2.0
    assert (row["max_disp_diff_px"], row["mean_disp_diff_px"]) == (2.0, 0.5)
    assert (row["delta_epe"], row["delta_bad_3"]) == (0.25, -0.5)
    failed = {**row, "error": "RuntimeError: Exception from core.cpp:\n\nFakeQuantize on weights"}
    table = rows_table({"rows": [reference, row, failed]})
    assert "mean Δdisp px" in table and "+0.250" in table and "-0.50" in table
    assert len(table.splitlines()) == 4  # the header, two rows and the error on one line
    assert "error: RuntimeError: Exception from core.cpp: FakeQuantize on weights" in table


def test_the_user_call_row_is_measured_and_scored_against_the_plain_path(cpu_bf16):
    config = BenchConfig(cases=("dicc-plain?precision=fp32", "dicc-user"), sizes=(TINY,),
                         precisions=("bf16",),
                         repeats=1, warmup=0, isolate=False, peak=False, flops=False,
                         accuracy_frames=1)
    document = run_bench(config)
    plain, user = document["rows"]
    assert (plain["precision"], user["precision"], user["engine"]) == ("fp32", "bf16", "torch")
    assert user["reference"] == "dicc-plain?precision=fp32" and user["latency_ms"] > 0
    assert 0 <= user["mean_disp_diff_px"] <= user["max_disp_diff_px"] < 3
    assert plain["epe"] > 0 and 0 <= plain["bad_3"] <= 100
    assert user["delta_epe"] == pytest.approx(user["epe"] - plain["epe"])
    assert user["matching_ms"] > 0  # the probe sees the user call's matching net
