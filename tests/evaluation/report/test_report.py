"""``dicc report``: a quick report on a tiny configuration (SSD, SGBM, a fresh tiny DICC
checkpoint, an unshipped model), its self-containment, its agreement with ``dicc eval``,
resume, the pieces it is built from, bad input, and a headless-Chromium rendering."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from PIL import Image

import dicc
from dicc.cli import main
from dicc.datasets import RDSDataset
from dicc.errors import UsageError
from dicc.evaluation.report.cells import interval
from dicc.evaluation.report.domains import SWEEPS, Downscaled, sweep_values
from dicc.evaluation.report.figures import matching_distribution, pick_probes
from dicc.evaluation.report.render import Document, Paragraph, Section, Table, to_html
from dicc.evaluation.report.run import ReportConfig, run_report, spec_texts
from dicc.evaluation.scoring.runner import EvalConfig, run_eval
from dicc.hub.checkpoint import save_checkpoint
from rdsgen import RDSParams
from rdsgen.generate import write_dataset

SECTIONS = ("1. Random-dot stereograms", "2. Cross-domain", "3. Robustness sweeps",
            "4a. Common corruptions", "4b. Gradient attacks", "4c. Monocular reliance",
            "5. Pictures",
            "6. Parameters, runtime (warm) and memory", "7. The verdict: which networks match")
TINY = RDSParams(height=64, width=96, max_disp=12.0, min_disp=2.0, max_objects=2)
DATA_URI = re.compile(r"data:image/png;base64,[A-Za-z0-9+/=]+")
# The tables' CSV and LaTeX files, carried by the page as download links.
TABLE_LINK = re.compile(r'<a download="[^"]+" href="data:(text/csv|application/x-tex);base64,'
                        r'[A-Za-z0-9+/=]+">')


def _tiny_checkpoint(folder: Path) -> Path:
    model = dicc.build_model("dicc", max_disp=12)
    save_checkpoint(model, folder / "tiny", dataset={"name": "rds", "params": TINY.to_dict()})
    return folder / "tiny"


# A user's network, outside the project: a sum-of-absolute-differences block matcher.
USER_NET = """
import torch
import torch.nn.functional as F


class BlockMatcher(torch.nn.Module):
    def __init__(self, max_disp=12):
        super().__init__()
        self.max_disp = max_disp

    def forward(self, left, right):
        grey_l, grey_r = left.mean(1, keepdim=True), right.mean(1, keepdim=True)
        costs = [F.avg_pool2d((grey_l - F.pad(grey_r, (d, 0))[..., : grey_r.shape[-1]]).abs(),
                              5, 1, 2) for d in range(self.max_disp)]
        return torch.cat(costs, 1).argmin(1).float()


def make(max_disp=12):
    return BlockMatcher(max_disp)
"""
USER_SPEC = "user_blocks:make"


@pytest.fixture(scope="module")
def report(tmp_path_factory, unshipped_in_module):
    """A quick report: SSD, SGBM, a fresh tiny DICC trained on nothing (its sidecar says
    RDS, so it sets the test statistics), a planned checkpoint that is not shipped, and a
    user's network given as package.module:factory with a label."""
    root = tmp_path_factory.mktemp("report")
    checkpoint = _tiny_checkpoint(root)
    (root / "user_blocks.py").write_text(USER_NET)
    sys.path.insert(0, str(root))
    out = root / "out"
    argv = ["report", "--quick", "--out", str(out), "--cache", str(root / "cache"),
            "--models", "ssd", "sgbm", str(checkpoint), unshipped_in_module, USER_SPEC,
            "--model-label", f"{USER_SPEC}=Blocks (user)", "--trained-on", f"{USER_SPEC}=nothing",
            "--frames", "5", "--sweep-frames", "1", "--sweep-points", "2", "--real-scale", "8",
            "--corruptions", "gaussian_noise", "--corruption-frames", "2", "--attack-frames", "1",
            # One thread: on a shared 2-core machine a second one mostly waits.
            "--threads", "1"]
    try:
        assert main(argv) == 0
    finally:
        sys.path.remove(str(root))
    return {"unshipped": unshipped_in_module, "out": out, "checkpoint": str(checkpoint),
            "cache": root / "cache",
            "json": json.loads((out / "report.json").read_text())}


def _score(report, model: str, domain: str) -> dict:
    return next(s for s in report["json"]["scores"]
                if s["model_spec"] == model and s["domain_key"] == domain)


def test_a_user_network_is_scored_and_named_by_its_label(report):
    markdown = (report["out"] / "report.md").read_text()
    assert "Blocks (user)" in markdown and USER_SPEC not in markdown.split("## 1.")[1]
    # A block matcher on random dots: far better than a constant guess (EPE of several px).
    assert _score(report, USER_SPEC, "rds")["pooled"]["all"]["epe"] < 2.0


def test_the_models_table_gives_each_models_training_budget(report):
    lines = (report["out"] / "report.md").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if "| training (steps" in line)
    table = [line.split(" | ") for line in lines[start:lines.index("", start)]]
    column = table[0].index("training (steps, minutes of training steps)")
    rows = {row[0]: row for row in table}
    assert rows["| ssd"][column] == "none" and rows["| Blocks (user)"][column] == "unknown"
    # The tiny checkpoint was saved at step 0 without a training clock.
    assert rows[f"| {report['checkpoint']}"][column] == "0 steps, minutes not recorded"


def test_quick_report_writes_html_and_markdown_with_all_five_sections(report):
    out = report["out"]
    page, markdown = (out / "report.html").read_text(), (out / "report.md").read_text()
    for title in SECTIONS:
        assert f"<h2>{title}" in page and f"## {title}" in markdown
    for text in (page, markdown):
        # The paper's RDS rows, the unshipped model with how to get it, and how long it took.
        assert "1.02" in text and "51.21" in text and "98.26" in text
        assert report["unshipped"] in text and "not available" in text and "dicc train" in text
        assert "Made in" in text and "Quick mode" in text
    links = re.findall(r"\]\((report_files/[^)]+\.png)\)", markdown)
    for link in links:
        assert (out / link).read_bytes().startswith(b"\x89PNG")
    # Every picture of the Markdown twin is also embedded in the page.
    assert len(links) == len(DATA_URI.findall(page)) == len(set(links))
    for sweep in SWEEPS:
        assert f"report_files/sweep-{sweep.key}.png" in links
    assert any(link.endswith("-curves.png") for link in links)
    assert any(link.endswith("-entropy.png") for link in links)


def test_html_refers_to_nothing_outside_itself(report):
    page = (report["out"] / "report.html").read_text()
    sources = re.findall(r'src="([^"]*)"', page)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    assert len(TABLE_LINK.findall(page)) == 2 * page.count("<table>")
    rest = TABLE_LINK.sub("", DATA_URI.sub("", page))
    for needle in ("http", "href=", "url(", "@import", "<script", "<link"):
        assert needle not in rest


def test_tables_hold_what_dicc_eval_measures(report):
    """The report's SSD score on the RDS test set is the runner's on the same frames."""
    cache_files = list(report["cache"].glob("rds-*.h5"))
    reference = next(p for p in cache_files
                     if RDSDataset(p, split="train").params == {
                         **TINY.to_dict(), "n": 5, "test_fraction": 0.0, "seed": 1000})
    result = run_eval(EvalConfig(model="ssd", data=str(reference), split="train", limit=5))
    ours = _score(report, "ssd", "rds")["pooled"]["all"]
    assert ours["epe"] == pytest.approx(result.pooled["all"]["epe"], rel=1e-9)
    assert ours["bad_3"] == pytest.approx(result.pooled["all"]["bad_3"], rel=1e-9)
    markdown = (report["out"] / "report.md").read_text()
    assert f"| ssd | nothing (no learning) | {ours['epe']:.2f} [" in markdown


CELL = re.compile(r"(\d+\.\d+) \[(\d+\.\d+), (\d+\.\d+)\]")


def _section(markdown: str, title: str) -> str:
    return markdown.split(f"## {title}")[1].split("\n## ")[0]


def test_table_cells_carry_intervals_that_hold_the_value(report):
    markdown = (report["out"] / "report.md").read_text()
    protocol = _section(markdown, "1.").split("**Protocol 1")[1].split("**Protocol 2")[0]
    ssd = next(line for line in protocol.splitlines() if line.startswith("| ssd |"))
    cells = CELL.findall(ssd)
    assert len(cells) == 6  # EPE, bad-1/2/3, EPE noc, bad-3 noc
    for value, low, high in cells:
        assert float(low) <= float(value) <= float(high)
    # The interval is over the 5 frames: wider than nothing, and the estimate is the pooled one.
    epe = _score(report, "ssd", "rds")["pooled"]["all"]["epe"]
    assert cells[0][0] == f"{epe:.2f}" and float(cells[0][2]) > float(cells[0][1])


def test_real_pairs_get_the_photometric_error_and_its_ratio_to_sgbm(report):
    section = _section((report["out"] / "report.md").read_text(), "2.")
    table = section.split("| photometric L1 | ÷ SGBM |")[1].split("\n\n")[0]
    rows = {line.split(" | ")[0]: line.split(" | ") for line in table.splitlines()
            if line.startswith("| ")}
    l1 = {spec: _score(report, spec, "motorcycle")["per_image"][0]["photometric"]["l1"]
          for spec in ("ssd", "sgbm")}
    # One pair at 1/8 size: the bare pooled value, no interval.
    assert rows["| ssd"][-2] == f"{l1['ssd']:.2f}" and rows["| sgbm"][-2] == f"{l1['sgbm']:.2f}"
    assert rows["| sgbm"][-1] == "1.00 |"
    assert rows["| ssd"][-1] == f"{l1['ssd'] / l1['sgbm']:.2f} |"
    assert 0 < l1["sgbm"] < 255
    # ... and the targets table divides by SGBM's on the same frames.
    targets = section.split("Generalization targets")[1]
    sgbm = next(line for line in targets.splitlines() if line.startswith("| sgbm |"))
    assert sgbm.count("1.00 (–)") == 3


def test_the_papers_rows_stand_in_their_own_table(report):
    section = _section((report["out"] / "report.md").read_text(), "1.")
    paper, measured = section.split("**Protocol 1")
    assert "DICC (paper)" in paper and "51.21" in paper
    assert "(paper)" not in measured and "51.21" not in measured


def test_results_files_keep_per_frame_metrics(report):
    files = list((report["out"] / "results").glob("*.json"))
    assert files
    for path in files:
        stored = json.loads(path.read_text())
        if stored.get("not_attackable"):  # stored so that --resume does not try again
            assert stored["model_spec"] in ("sgbm", USER_SPEC) and "@" in stored["domain_key"]
            continue
        rows = stored["per_image"]
        assert len(rows) == stored["evaluated"] >= 1
        assert {"epe", "bad_3"} <= set(rows[0]["metrics"]["all"]) and rows[0]["pixels"]["all"] >= 0


def test_report_json_names_no_file_of_the_machine_that_made_it(report):
    """docs/report/report.json is shipped: the scores must not hold the frames' cache paths
    (the config echoes only what the command line said: here an explicit --cache)."""
    scores = json.dumps(report["json"]["scores"])
    assert str(report["cache"]) not in scores and '"path"' not in scores


def test_tables_are_also_csv_and_booktabs_latex_files_linked_from_the_markdown(report):
    out = report["out"]
    markdown = (out / "report.md").read_text()
    links = re.findall(r"\[CSV\]\((report_files/[^)]+\.csv)\), "
                       r"\[LaTeX\]\((report_files/[^)]+\.tex)\)", markdown)
    # One pair per table (picture grids are tables of class "grid" in the page).
    assert len(links) == (out / "report.html").read_text().count("<table>") > 10
    for csv_link, tex_link in links:
        rows = list(csv.reader(io.StringIO((out / csv_link).read_text())))
        assert len(rows) >= 2 and len({len(r) for r in rows}) == 1
        tex = (out / tex_link).read_text()
        assert tex.count("\\toprule") == tex.count("\\midrule") == tex.count("\\bottomrule") == 1
        body = tex.split("\\begin{tabular}")[1]
        # Underscores and percent signs are escaped: nothing LaTeX would misread.
        assert re.search(r"(?<!\\)[_%]", body) is None
    protocol = next(t for c, t in links if "protocol-1" in c)
    assert "ssd & nothing (no learning) & " in (out / protocol).read_text()


def test_corruption_and_attack_sections_show_every_model(report):
    markdown = (report["out"] / "report.md").read_text()
    corruptions, attacks = _section(markdown, "4a."), _section(markdown, "4b.")
    for name in ("ssd", "sgbm", report["checkpoint"], "Blocks (user)"):
        assert f"| {name} |" in corruptions and f"| {name} |" in attacks
    sgbm = next(line for line in corruptions.splitlines() if line.startswith("| sgbm |"))
    assert "| 1.00 [1.00, 1.00] |" in sgbm  # the reference of the mCE
    for name in ("sgbm", "Blocks (user)"):  # OpenCV; argmin outside autograd
        row = next(line for line in attacks.splitlines() if line.startswith(f"| {name} |"))
        assert "not attackable by gradient" in row
    assert "report_files/corruption-noise.png" in corruptions
    assert "report_files/attacks-epe.png" in attacks
    # A corrupted view changes the errors it claims to: noise at severity 3 hurts SGBM. On
    # two 64x96 frames SGBM's bad-3 is under 1 % (a few dozen pixels), too few to order
    # clean and noisy frames by; its EPE and bad-1 rise on every frame.
    clean = _score(report, "sgbm", "rds")["per_image"][:2]
    noisy = _score(report, "sgbm", "gaussian_noise-3-both")["per_image"]
    assert [r["frame"] for r in noisy] == [r["frame"] for r in clean]
    for key in ("epe", "bad_1"):
        assert all(n["metrics"]["all"][key] > c["metrics"]["all"][key]
                   for n, c in zip(noisy, clean, strict=True)), key


def test_paired_comparisons_cover_rds_models_sgbm_and_the_users_network(report):
    section = _section((report["out"] / "report.md").read_text(), "1.")
    table = section.split("**Paired comparisons")[1]
    pairs = {tuple(line.split(" | ")[:2]) for line in table.splitlines() if line.startswith("| ")}
    tiny = report["checkpoint"]
    assert {("| sgbm", tiny), ("| sgbm", "Blocks (user)"), (f"| {tiny}", "Blocks (user)")} <= pairs
    assert not any("ssd" in pair for pair in pairs)  # SSD learns nothing: not compared
    verdicts = {"A better", "B better", "no difference at 95 %"}
    assert any(verdict in table for verdict in verdicts)


def test_sweeps_change_the_data_they_claim_to(report):
    """Matching fails on anti-correlated dots and on a misaligned right view."""
    for clean, broken in (("correlation=1", "correlation=-1"), ("vertical=0", "vertical=3")):
        for model in ("ssd", "sgbm"):
            # The unchanged end of a sweep is the protocol test set's first frame(s), not
            # scored again.
            assert _score(report, model, clean)["rows_of"] == "rds"
            before = interval(_score(report, model, clean), "bad_3").estimate
            after = interval(_score(report, model, broken), "bad_3").estimate
            assert after > before + 10, (model, clean, before, broken, after)


def test_models_search_each_domains_range_and_the_checkpoint_sets_the_test_data(report):
    scores = report["json"]
    assert "training data of" in scores["reference"] and report["checkpoint"] in scores["reference"]
    tiny = report["checkpoint"]
    assert _score(report, tiny, "rds")["run_max_disp"] == 12
    assert _score(report, tiny, "range")["run_max_disp"] == 18  # 12 * 1.5, beyond training
    assert _score(report, "sgbm", "motorcycle")["run_max_disp"] == 27  # 216 / 8
    models = {m["spec"]: m for m in scores["models"]}
    assert models[report["unshipped"]]["missing"] and models[tiny]["trained_on"] == "rds"


def test_resume_reuses_stored_evaluations_and_a_model_that_cannot_run_is_noted(tmp_path):
    """At 1/16 size the Motorcycle pair (31x46) is smaller than DICC accepts (48 px): that
    cell is noted, not fatal, and not stored, so that a resumed run tries it again."""
    model = dicc.build_model("dicc-norefine", max_disp=12)
    save_checkpoint(model, tmp_path / "small", dataset={"name": "rds", "params": TINY.to_dict()})
    spec = str(tmp_path / "small")
    config = ReportConfig.preset(
        quick=True, out=str(tmp_path / "out"), cache=str(tmp_path / "cache"),
        models=(spec, "sgbm"), frames=1, sweep_frames=1, sweep_points=2, real_scale=16,
        threads=1)
    first = run_report(config, log=lambda line: None)
    markdown = (tmp_path / "out" / "report.md").read_text()
    assert f"{spec} on motorcycle, 1/16 size: " in markdown
    assert f"{spec} (cannot run: " in markdown
    # Two stored files damaged (was: JSONDecodeError): scored again, with a note each.
    damaged = sorted((tmp_path / "out" / "results").glob("*.json"))[:2]
    damaged[0].write_bytes(b"\xdc\x00 not JSON")
    damaged[1].write_text("[1]")
    notes = []
    again = run_report(dataclasses.replace(config, resume=True), log=notes.append)
    assert first.reused == 0 and again.reused == first.evaluations - 3
    assert sorted(line for line in notes if "is not a result file" in line) == [
        f"note: {path} is not a result file of dicc report (not a score in JSON); scoring it "
        "again" for path in damaged]
    assert all("model_spec" in json.loads(path.read_text()) for path in damaged)


# ---------------------------------------------------------------------------- pieces


def test_matching_distribution_is_softmax_of_minus_cost_at_the_pixels_cell():
    cost = torch.full((1, 5, 4, 6), 3.0)
    cost[0, 2, 1, 2] = -3.0  # pixel (y, x) with y // 3 == 1, x // 3 == 2
    disparity, probability = matching_distribution({"cost": cost}, 4, 7, stride=3)
    assert disparity.tolist() == [0, 3, 6, 9, 12]
    assert probability.sum() == pytest.approx(1.0, abs=1e-6)
    assert int(np.argmax(probability)) == 2
    _, flat = matching_distribution({"cost": cost}, 0, 0, stride=3)
    assert np.allclose(flat, 0.2)


def test_probes_are_one_textured_visible_pixel_and_one_in_an_occlusion_or_hole(rds_h5):
    sample = RDSDataset(rds_h5, split="test")[0]
    textured, hidden = pick_probes(sample)
    assert bool(sample["noc"][textured.y, textured.x])
    assert not bool(sample["noc"][hidden.y, hidden.x])
    # Without occlusion or holes B falls back to the least textured pixel.
    clear = {**sample, "valid": torch.ones_like(sample["valid"]),
             "noc": torch.ones_like(sample["noc"])}
    assert pick_probes(clear)[1].kind == "least textured"


def test_downscaled_data_keeps_disparities_in_pixels_of_the_smaller_image(rds_h5):
    base = RDSDataset(rds_h5, split="test")
    small = Downscaled(base, 2)
    sample, full = small[0], base[0]
    assert sample["left"].shape == (3, 32, 48) and small.max_disp == base.max_disp / 2
    valid = sample["valid"]
    assert valid.any() and bool((sample["disp"][valid] < small.max_disp).all())
    # Nearest sampling: each kept pixel is a full-resolution pixel, its disparity halved.
    picked = full["disp"][::2, ::2][valid] / 2
    assert torch.allclose(sample["disp"][valid], picked)


def test_sweep_values_include_both_ends():
    for sweep in SWEEPS:
        values = sweep_values(sweep, 3)
        assert values[0] == sweep.values[0] and values[-1] == sweep.values[-1]
    assert sweep_values(SWEEPS[0], len(SWEEPS[0].values)) == SWEEPS[0].values


def test_html_escapes_text_from_paths_and_names():
    document = Document("t", [Paragraph('<script src="http://x">')],
                        [Section("s", [Table(["<b>"], [['a|"b"']])])])
    page = to_html(document)
    assert "<script" not in page and "&lt;script" in page and "&lt;b&gt;" in page


# ---------------------------------------------------------------------------- bad input


def _fails(capsys, argv: list[str], *words: str) -> None:
    assert main(["report", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dicc report: error:") and len(err.splitlines()) == 1
    for word in words:
        assert word in err


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    base = ["--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache"), "--quick"]
    _fails(capsys, [*base, "--models", "nosuchmodel"], "nosuchmodel")
    _fails(capsys, [*base, "--models", "ssd", "--data", "nosuchdata:/x"], "nosuchdata")
    _fails(capsys, [*base, "--models", "ssd", "--sweep-points", "9"], "--sweep-points")
    _fails(capsys, [*base, "--models", "ssd", "--height", "20"], "--height")
    _fails(capsys, [*base, "--models", "ssd", "--width", "64"], "--width")
    _fails(capsys, [*base, "--models", "ssd", "--threads", "-1"], "--threads")
    _fails(capsys, [*base, "--models", "ssd", "--corruptions", "nosuchblur"], "nosuchblur")
    _fails(capsys, [*base, "--models", "ssd", "--severities", "6"], "severity")
    _fails(capsys, [*base, "--models", "ssd", "--eps", "0"], "--eps")
    _fails(capsys, [*base, "--models", "ssd", "--attack-frames", "-1"], "--attack-frames")
    _fails(capsys, [*base, "--models", "ssd", "--rds", str(tmp_path / "none.h5")], "none.h5")
    empty = tmp_path / "empty.h5"
    write_dataset(RDSParams(n=2, test_fraction=0.0, height=64, width=96, max_disp=12.0), empty)
    linked = tmp_path / "linked.h5"  # was: KeyError from h5py on the link to a non-HDF5 file
    write_dataset(RDSParams(n=2, test_fraction=0.5, height=64, width=96, max_disp=12.0), linked)
    (tmp_path / "junk.bin").write_bytes(b"not HDF5" * 64)
    with h5py.File(linked, "a") as f:
        del f["test/left"]
        f["test/left"] = h5py.ExternalLink("junk.bin", "/test/left")
    _fails(capsys, [*base, "--models", "ssd", "--rds", str(linked)], "external link to junk.bin")
    _fails(capsys, [*base, "--models", "ssd", "--no-motorcycle", "--data", str(empty),
                    "--data-split", "test"], "no frames")
    pairs = tmp_path / "pairs"
    pairs.mkdir()
    for name in ("scene_left.png", "scene_right.png"):
        (pairs / name).write_bytes(b"not an image")
    _fails(capsys, [*base, "--models", "ssd", "--no-motorcycle", "--data", f"pairs:{pairs}"],
           "scene_left.png")


# ---------------------------------------------------------------------------- a real browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _page_requests(browser: str, page: Path, folder: Path) -> tuple[bytes, list[str]]:
    """Screenshot of ``page`` and the network requests the page itself made (read from
    Chromium's net log: the browser's own background requests have no initiator)."""
    shot, netlog = folder / "shot.png", folder / "netlog.json"
    subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
         "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", f"--user-data-dir={folder / 'profile'}", f"--log-net-log={netlog}",
         f"--screenshot={shot}", "--window-size=1280,2000", page.as_uri()],
        check=True, timeout=120, capture_output=True,
    )
    log = json.loads(netlog.read_text())
    start = log["constants"]["logEventTypes"]["URL_REQUEST_START_JOB"]
    requests = [event["params"]["url"] for event in log["events"]
                if event["type"] == start and event.get("params", {}).get("url")
                and event["params"].get("initiator") != "not an origin"]
    return shot.read_bytes() if shot.is_file() else b"", requests


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium browser installed "
                    "(Debian: apt-get install chromium); the HTML rendering test needs one")
def test_report_renders_in_headless_chromium_without_network(report, tmp_path):
    (tmp_path / "a").mkdir()
    shot, requests = _page_requests(CHROMIUM, report["out"] / "report.html", tmp_path / "a")
    assert len(shot) > 20_000
    pixels = np.asarray(Image.open(io.BytesIO(shot)).convert("L"), dtype=np.float32)
    assert pixels.shape == (2000, 1280) and pixels.std() > 10  # text, tables, pictures
    assert [u for u in requests if not u.startswith(("file:", "data:"))] == []
    # Negative control: a page with one external image is caught making a request.
    control = tmp_path / "control.html"
    control.write_text('<!DOCTYPE html><p>x</p><img src="http://127.0.0.1:9/x.png">')
    (tmp_path / "b").mkdir()
    _, requests = _page_requests(CHROMIUM, control, tmp_path / "b")
    assert "http://127.0.0.1:9/x.png" in requests


def test_a_label_may_hold_an_equals_sign_and_a_spec_its_options():
    specs = ["ssd", "um:make?k=v"]
    texts = spec_texts(("ssd=a=b (c=d)", "um:make?k=v=x=y"), "--model-label", specs)
    assert texts == {"ssd": "a=b (c=d)", "um:make?k=v": "x=y"}
    for item, words in (("sgbm=x", "sgbm is not one of the models (ssd, um:make?k=v)"),
                        ("ssd", "expected SPEC=TEXT"), ("ssd=", "the text after ssd= is empty")):
        with pytest.raises(UsageError, match=re.escape(words)):
            spec_texts((item,), "--model-label", specs)
