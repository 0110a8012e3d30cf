"""Tables, ratios and targets of a ``dicc bench`` document (dicc.bench.run), as text or Markdown.

The Markdown goes into a marked section of a file (``<!-- bench:models -->`` ...
``<!-- /bench:models -->``), so that the rest of the file (docs/benchmarks.md) stays as its
authors wrote it.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dicc.errors import UsageError
from dicc.files import atomic_write

BEGIN, END = "<!-- bench:models -->", "<!-- /bench:models -->"
ERROR_CHARS = 240  # a failed row's error in the table (the JSON keeps all of it)

# The targets of the performance issue: (key, what, threshold, higher is better).
TARGETS = {
    "vs_baseline3d_speed": ("DICC vs Baseline3D, latency (x faster, same precision)", 5.0, True),
    "vs_baseline3d_memory": ("DICC chunked vs Baseline3D, peak memory (x less)", 10.0, True),
    "vs_plain_speed": ("DICC vs its plain implementation fp32 (x faster)", 5.0, True),
    "matching_efficiency": ("Matching net GFLOP/s / measured peak (same precision)", 0.5, True),
    # Full SGBM mode (OpenCV's MODE_SGBM); the goal is 15x, the aim 8x.
    "vs_sgbm_latency": ("fastest accurate DICC / SGBM latency (x slower)", 15.0, False),
    # 3WAY (2-3x faster than full SGBM): what a speed-minded user runs; reported beside.
    "vs_sgbm3way_latency": ("fastest accurate DICC / SGBM 3WAY latency (x slower)", None, False),
}
ACCURATE_EPE_PX = 0.05  # a path is accurate within this EPE change (px) of the plain fp32 one


def _fmt(value: Any, spec: str) -> str:
    return "" if value is None else format(value, spec)


def is_fast_dicc(row: dict[str, Any]) -> bool:
    """A row of the full DICC model with the optimised matching path."""
    return (row["name"] == "dicc" and not row.get("error")
            and row["options"].get("matching_impl", "fast") == "fast")


def is_accurate(row: dict[str, Any]) -> bool:
    """A row whose output is the plain fp32 one: fp32, or an EPE change on the accuracy
    frames (``--accuracy``) of at most :data:`ACCURATE_EPE_PX` pixels."""
    change = row.get("delta_epe")
    return row["precision"] == "fp32" if change is None else change <= ACCURATE_EPE_PX


def sgbm_mode(row: dict[str, Any]) -> str:
    """The OpenCV mode of an ``sgbm`` row (its default: ``sgbm_3way``)."""
    return row["options"].get("mode", "sgbm_3way")


def peak_gflops(peaks: list[dict[str, Any]], precision: str) -> float | None:
    """The best kernel GFLOP/s measured in ``precision`` (the machine's achievable peak)."""
    values = [p["gflops_per_s"] for p in peaks if p.get("precision") == precision
              and p.get("gflops_per_s")]
    return max(values) if values else None


def matching_rate(row: dict[str, Any]) -> float | None:
    """Achieved GFLOP/s of ``matching_cost`` in a row."""
    if row.get("matching_gflops") and row.get("matching_ms"):
        return row["matching_gflops"] / (row["matching_ms"] / 1e3)
    return None


ROW_COLUMNS: list[tuple[str, str, Callable[[dict[str, Any], list], str]]] = [
    ("case", "l", lambda r, _: r["case"]),
    ("size", "l", lambda r, _: r["size"]),
    ("prec", "l", lambda r, _: r["precision"]),
    ("ms", "r", lambda r, _: _fmt(r.get("latency_ms"), ".1f")),
    ("fps", "r", lambda r, _: _fmt(r.get("fps"), ".2f")),
    ("peak MiB", "r", lambda r, _: _fmt(r.get("peak_mib"), ".0f")),
    ("fwd MiB", "r", lambda r, _: _fmt(_forward_mib(r), ".0f")),
    ("params", "r", lambda r, _: _fmt(r.get("params"), ",")),
    ("GFLOPs", "r", lambda r, _: _fmt(r.get("gflops"), ".1f")),
    ("match GFLOPs", "r", lambda r, _: _fmt(r.get("matching_gflops"), ".1f")),
    ("match ms", "r", lambda r, _: _fmt(r.get("matching_ms"), ".1f")),
    ("match GFLOP/s", "r", lambda r, _: _fmt(matching_rate(r), ".1f")),
    ("% peak", "r", lambda r, peaks: _fmt(_efficiency(r, peaks), ".0%")),
    ("compile s", "r", lambda r, _: _fmt(r.get("compile_s"), ".1f")),
    ("vs plain", "r", lambda r, _: _fmt(r.get("speedup_vs_reference"), ".2f") + (
        "x" if r.get("speedup_vs_reference") else "")),
    ("max Δdisp px", "r", lambda r, _: _fmt(r.get("max_disp_diff_px"), ".2g")),
    ("mean Δdisp px", "r", lambda r, _: _fmt(r.get("mean_disp_diff_px"), ".2g")),
    ("EPE", "r", lambda r, _: _fmt(r.get("epe"), ".3f")),
    ("bad-3 %", "r", lambda r, _: _fmt(r.get("bad_3"), ".2f")),
    ("ΔEPE", "r", lambda r, _: _fmt(r.get("delta_epe"), "+.3f")),
    ("Δbad-3", "r", lambda r, _: _fmt(r.get("delta_bad_3"), "+.2f")),
]


def _forward_mib(row: dict[str, Any]) -> float | None:
    """What the forward pass added to the process's RSS high-water (model and inputs were
    loaded before)."""
    if row.get("peak_mib") is None or row.get("baseline_mib") is None:
        return None
    return row["peak_mib"] - row["baseline_mib"]


def _efficiency(row: dict[str, Any], peaks: list[dict[str, Any]]) -> float | None:
    rate, peak = matching_rate(row), peak_gflops(peaks, row["precision"])
    return rate / peak if rate and peak else None


def table(header: Sequence[str], align: Sequence[str], body: list[list[str]], markdown: bool
          ) -> str:
    """An aligned text table, or a Markdown one."""
    if markdown:
        rule = "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"
        lines = ["| " + " | ".join(header) + " |", rule]
        return "\n".join(lines + ["| " + " | ".join(cells) + " |" for cells in body])
    widths = [max(len(row[i]) for row in [list(header), *body]) for i in range(len(header))]
    pad = [str.rjust if a == "r" else str.ljust for a in align]
    return "\n".join("  ".join(pad[i](cell, widths[i]) for i, cell in enumerate(cells)).rstrip()
                     for cells in [list(header), *body])


def rows_table(document: dict[str, Any], markdown: bool = False) -> str:
    """One line per measurement; failed ones show their error."""
    peaks = document.get("peaks", [])
    body = []
    for row in document["rows"]:
        if row.get("error"):  # in the last column, so that it widens no other
            cells = [row["case"], row["size"], row["precision"]]
            # One line however many the message has (OpenVINO's hold a whole pass trace).
            error = " ".join(str(row["error"]).split())[:ERROR_CHARS]
            body.append(cells + [""] * (len(ROW_COLUMNS) - 4) + [f"error: {error}"])
        else:
            body.append([cell(row, peaks) for _, _, cell in ROW_COLUMNS])
    return table([c[0] for c in ROW_COLUMNS], [c[1] for c in ROW_COLUMNS], body, markdown)


def peaks_table(document: dict[str, Any], markdown: bool = False) -> str:
    body = [[p.get("kernel", ""), p.get("precision", ""), _fmt(p.get("gflops_per_s"), ".1f")
             or f"error: {p.get('error')}"] for p in document.get("peaks", [])]
    return table(["peak kernel", "prec", "GFLOP/s"], ["l", "l", "r"], body, markdown)


def _pick(rows: list[dict[str, Any]], test: Callable[[dict[str, Any]], bool], key: str
          ) -> dict[str, Any] | None:
    """The row passing ``test`` with the smallest ``key``."""
    found = [r for r in rows if not r.get("error") and r.get(key) is not None and test(r)]
    return min(found, key=lambda r: r[key]) if found else None


def ratios(document: dict[str, Any]) -> list[dict[str, Any]]:
    """The figures the issue asks for, per size (and precision where it matters), each with
    its target and whether it is met; ``rows`` names the cases compared."""
    rows, peaks, out = document["rows"], document.get("peaks", []), []

    def add(key: str, size: str, precision: str, value: float, compared: str) -> None:
        what, threshold, higher = TARGETS[key]
        met = None if threshold is None else value >= threshold if higher else value <= threshold
        out.append({"key": key, "what": what, "size": size, "precision": precision,
                    "value": value, "target": threshold, "met": met, "rows": compared})

    for size in dict.fromkeys(r["size"] for r in rows):
        here = [r for r in rows if r["size"] == size]
        for precision in dict.fromkeys(r["precision"] for r in here):
            same = [r for r in here if r["precision"] == precision]
            dicc = _pick(same, is_fast_dicc, "latency_ms")
            base = _pick(same, lambda r: r["name"] == "baseline3d" and not r["compile"],
                         "latency_ms")
            if dicc and base:
                add("vs_baseline3d_speed", size, precision,
                    base["latency_ms"] / dicc["latency_ms"], f"{base['case']} / {dicc['case']}")
            chunked = _pick(same, lambda r: is_fast_dicc(r)
                            and r["options"].get("matching_mode") == "chunked", "peak_mib")
            if chunked and base and base.get("peak_mib"):
                add("vs_baseline3d_memory", size, precision,
                    base["peak_mib"] / chunked["peak_mib"], f"{base['case']} / {chunked['case']}")
            rated = [r for r in same if is_fast_dicc(r) and _efficiency(r, peaks)]
            if rated:
                best = max(rated, key=lambda r: _efficiency(r, peaks))
                add("matching_efficiency", size, precision, _efficiency(best, peaks), best["case"])
        dicc = _pick(here, is_fast_dicc, "latency_ms")
        plain = _pick(here, lambda r: r["name"] == "dicc" and r["precision"] == "fp32"
                      and r["options"].get("matching_impl") == "plain" and not r["compile"],
                      "latency_ms")
        if dicc and plain:
            add("vs_plain_speed", size, dicc["precision"], plain["latency_ms"] / dicc["latency_ms"],
                f"{plain['case']} fp32 / {dicc['case']} {dicc['precision']}")
        fastest = _pick(here, lambda r: is_fast_dicc(r) and is_accurate(r), "latency_ms")
        for key, mode in (("vs_sgbm_latency", "sgbm"), ("vs_sgbm3way_latency", "sgbm_3way")):
            sgbm = _pick(here, lambda r, m=mode: r["name"] == "sgbm" and sgbm_mode(r) == m,
                         "latency_ms")
            if fastest and sgbm:
                add(key, size, fastest["precision"], fastest["latency_ms"] / sgbm["latency_ms"],
                    f"{fastest['case']} {fastest['precision']} / {sgbm['case']}")
    return out


def ratios_table(document: dict[str, Any], markdown: bool = False) -> str:
    body = []
    for r in ratios(document):
        sign = ">=" if TARGETS[r["key"]][2] else "<="
        goal = "" if r["target"] is None else f"{sign} {r['target']:g}"
        verdict = {None: "beside", True: "met", False: "not met"}[r["met"]]
        body.append([r["what"], r["size"], r["precision"], r["rows"], f"{r['value']:.2f}",
                     goal, verdict])
    return table(["target", "size", "prec", "compared", "measured", "goal", ""],
                 ["l", "l", "l", "l", "r", "r", "l"], body, markdown)


def _machine_line(document: dict[str, Any]) -> str:
    m = document.get("machine", {})
    gpu = f", GPU {m['gpu']}" if m.get("gpu") else ""
    return (f"{m.get('cpu', '?')}, {m.get('cpus', '?')} CPUs, {m.get('threads', '?')} threads"
            f"{gpu}; device {m.get('device', '?')}; torch {m.get('torch', '?')}, OpenCV "
            f"{m.get('opencv', '?')}, dicc {m.get('dicc', '?')}; {m.get('date', '?')}")


def text_report(document: dict[str, Any]) -> str:
    """Everything, for the terminal."""
    parts = [_machine_line(document), "", rows_table(document)]
    if document.get("peaks"):
        parts += ["", peaks_table(document)]
    if ratios(document):
        parts += ["", ratios_table(document)]
    return "\n".join(parts)


def markdown_section(document: dict[str, Any]) -> str:
    """The marked Markdown section (markers included)."""
    parts = [
        BEGIN,
        f"Measured on: {_machine_line(document)}.",
        "",
        "Commands (each row is the median of its command's `--repeats` timed runs after "
        "`--warmup` untimed ones; `--resume` keeps the rows of earlier commands):",
        "",
        *(f"    {c}" for c in document.get("commands") or [document.get("command", "")]),
        "",
        rows_table(document, markdown=True),
    ]
    if document.get("peaks"):
        parts += ["", peaks_table(document, markdown=True)]
    if ratios(document):
        parts += ["", ratios_table(document, markdown=True)]
    return "\n".join(parts + [END])


def read_markdown(path: str | Path) -> str:
    """The text of the Markdown file ``path`` that ``--markdown`` refreshes ("" where it does
    not exist yet); a one-line UsageError for a file that is not UTF-8 text (a binary file
    given by mistake), which the run would otherwise meet only after its last row."""
    path = Path(path)
    if not path.is_file():
        return ""
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        byte = err.object[err.start]
        raise UsageError(f"--markdown {path} is not a UTF-8 text file (byte {byte:#04x} at "
                         f"offset {err.start}); name a Markdown file, or a new one") from None
    except OSError as err:
        raise UsageError(f"--markdown {path} cannot be read ({err.strerror}); name a "
                         "readable Markdown file") from None


def update_markdown(path: str | Path, document: dict[str, Any]) -> Path:
    """Replace the marked section of ``path`` (append it if the file has none, create the file
    if missing); the rest of the file is left byte for byte."""
    path = Path(path)
    text = read_markdown(path)
    section = markdown_section(document)
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.DOTALL)
    if pattern.search(text):
        text = pattern.sub(lambda _: section, text, count=1)
    else:
        text = text + ("\n" if text and not text.endswith("\n") else "") + (
            "\n" if text else "") + section + "\n"
    return atomic_write(path, lambda f: f.write(text.encode()))
