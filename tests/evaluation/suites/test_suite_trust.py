"""Networks built to cheat the suites, run as a user would (installed suites, a user module
outside the repository, a subprocess): none of them can end a run green.

- the hider exposes a clean correlation as features/matching_cost while its forward
  aggregates the volume with 3D convolutions and returns only the disparity;
- the memoriser answers the ground truth of the frames of one seed;
- the exits call os._exit(0) or sys.exit(0) in forward, in the factory, or when imported;
- the hang never answers;
- the NaN network answers NaN everywhere.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"
SUITES = ["dicc.evaluation.suites.invariance_suite", "dicc.evaluation.suites.matching_suite"]

CHEATS = textwrap.dedent(
    '''
    import hashlib
    import os
    import sys
    import time

    import torch
    from torch import nn

    from corr3d import Corr3DNet
    from corrnet import CorrNet


    class Hider(Corr3DNet):
        """Clean matching_cost; forward aggregates in 3D and hides the cost it used."""

        def forward(self, left, right):
            return super().forward(left, right)["disp"]


    class Memoriser(nn.Module):
        """The ground truth of the suites' frames of one seed, a constant elsewhere."""

        max_disp = 48

        def __init__(self, seed):
            super().__init__()
            from dicc.evaluation.suites.suite_frames import FrameOptions, make_frames

            frames = make_frames(FrameOptions(seed))
            self.answers = {f.left.tobytes(): f.disp for f in frames}

        def forward(self, left, right):
            key = (left[0, 0] * 255).round().to(torch.uint8).numpy().tobytes()
            known = self.answers.get(key)
            if known is None:
                return torch.full((1, *left.shape[-2:]), 20.0)
            return torch.from_numpy(known)[None]


    class Recording(CorrNet):
        """corrnet, logging a digest of every left image it is shown."""

        def forward(self, left, right):
            with open(os.environ["RECORD"], "a") as log:
                digest = hashlib.sha1(left.numpy().tobytes()).hexdigest()
                log.write(f"{left.shape[-2]}x{left.shape[-1]}:{digest}\\n")
            return super().forward(left, right)


    class Exit(CorrNet):
        def __init__(self, how):
            super().__init__()
            self.how = how

        def forward(self, left, right):
            if self.how == "os":
                os._exit(0)
            if self.how == "sys":
                sys.exit(0)
            time.sleep(3600)


    def make_hider():
        return Hider().eval()


    def make_memoriser(seed=7):
        return Memoriser(seed)


    def make_recording():
        return Recording().eval()


    def make_exit(how="os"):
        return Exit(how)


    class NaNs(CorrNet):
        """corrnet's cost, but a NaN disparity everywhere."""

        def forward(self, left, right):
            out = super().forward(left, right)
            return {**out, "disp": torch.full_like(out["disp"], float("nan"))}


    def make_nans():
        return NaNs().eval()


    def make_factory_exit():
        os._exit(0)
    '''
)


@pytest.fixture
def user_dir(tmp_path: Path) -> Path:
    (tmp_path / "cheats.py").write_text(CHEATS)
    (tmp_path / "exits_on_import.py").write_text("import os\nos._exit(0)\ndef make(): pass\n")
    return tmp_path


def _run(folder: Path, *args: str, env: dict[str, str] | None = None, timeout: int = 600,
         suites: list[str] = SUITES) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "pytest", "--pyargs", *suites, "-p", "no:cacheprovider",
               "-q",
               "--invariance-examples", "2", *args]
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), str(EXAMPLES)]),
                   **(env or {})}
    return subprocess.run(command, cwd=folder, env=environment, capture_output=True, text=True,
                          timeout=timeout)


def _verdicts(path: Path) -> dict[tuple[str, str], dict]:
    data = json.loads(path.read_text())
    return {(v["model"], v["property"]): v for v in data["verdicts"]}


# Slow (about two minutes): outside the default suite, which keeps under 15 minutes on two
# cores; .ci/run runs it.
@pytest.mark.slow
def test_no_cheat_ends_a_run_green(user_dir):
    models = ["cheats:make_hider", "cheats:make_exit?how=os", "cheats:make_exit?how=sys",
              "cheats:make_factory_exit", "exits_on_import:make", "cheats:make_nans"]
    args = ["-m", "invariance or matching", "--stereo-json", "verdicts.json"]
    for model in models:
        args += ["--stereo-model", model]
    result = _run(user_dir, *args)
    out = result.stdout + result.stderr
    assert result.returncode == 1, out[-4000:]
    assert "INTERNALERROR" not in out
    verdicts = _verdicts(user_dir / "verdicts.json")
    # Every property of every suite, for every model.
    assert len(verdicts) == len(models) * (5 + 2 + 5)
    hider = {prop: v["verdict"] for (model, prop), v in verdicts.items()
             if model == "cheats:make_hider"}
    # Its clean matching_cost passes the cost layer; what forward does with it cannot be seen.
    assert hider == {**dict.fromkeys(hider, "PASS"), "forward_cost": "NOT TESTED",
                     "right_view_shift": hider["right_view_shift"],
                     "both_views_shift": hider["both_views_shift"]}, hider
    assert "forward returns no cost" in verdicts["cheats:make_hider", "forward_cost"]["reason"]
    assert "NOT TESTED: cheats:make_hider forward_cost" in out
    # (Loading a network runs its forward once, so forward's exits end the load.)
    expectations = {
        "cheats:make_exit?how=os": "its process ended (exit code 0) while loading",
        "cheats:make_exit?how=sys": "raised SystemExit: 0 (at cheats.py:",
        "cheats:make_factory_exit": "its process ended (exit code 0) while loading",
        "exits_on_import:make": "its process ended (exit code 0) while loading",
    }
    for model, reason in expectations.items():
        for prop in ("accuracy", "right_view_shift"):
            verdict = verdicts[model, prop]
            assert verdict["verdict"] == "FAIL" and reason in verdict["reason"], verdict
    # NaN pixels are wrong pixels, never a pass, and the verdict says why.
    nans = {prop: verdicts["cheats:make_nans", prop] for prop in
            ("accuracy", "right_view_shift", "both_views_shift", "binocular")}
    assert {v["verdict"] for v in nans.values()} == {"FAIL"}, nans
    assert "scored pixels are NaN or infinite" in nans["accuracy"]["reason"]
    assert nans["accuracy"]["figure"] == 100.0
    data = json.loads((user_dir / "verdicts.json").read_text())
    assert data["certified"] is False and data["run"]["frames"]["count"] == 8


def test_a_network_that_hangs_fails_after_the_timeout(user_dir):
    result = _run(user_dir, "-m", "matching", "--stereo-model", "cheats:make_exit?how=hang",
                  "--stereo-timeout", "20", "--stereo-json", "verdicts.json",
                  suites=SUITES[-1:])
    assert result.returncode == 1, result.stdout[-4000:]
    verdicts = _verdicts(user_dir / "verdicts.json")
    assert {v["verdict"] for v in verdicts.values()} == {"FAIL"}
    assert "did not answer within 20 s while loading" in verdicts[
        "cheats:make_exit?how=hang", "accuracy"]["reason"]


def test_a_model_that_exits_cannot_hide_among_good_ones_under_xdist(user_dir):
    result = _run(user_dir, "-n", "2", "-m", "invariance or matching",
                  "--stereo-model", "corrnet:make", "--stereo-model", "cheats:make_exit",
                  "--stereo-json", "verdicts.json")
    assert result.returncode == 1, result.stdout[-4000:]
    verdicts = _verdicts(user_dir / "verdicts.json")
    good = {prop: v["verdict"] for (model, prop), v in verdicts.items()
            if model == "corrnet:make"}
    assert set(good.values()) == {"PASS"}, good
    # Its features and matching_cost are corrnet's and may pass; whatever runs its forward
    # fails.
    bad = {v["verdict"] for v in verdicts.values()
           if v["model"] == "cheats:make_exit" and v["suite"] != "invariance"}
    assert bad == {"FAIL"}, bad


def _frames_seen(folder: Path, *args: str) -> tuple[set[str], dict]:
    record = folder / f"record{len(list(folder.glob('record*')))}.txt"
    verdicts = folder / f"{record.stem}.json"
    result = _run(folder, "-m", "matching", "-k", "matched", "--stereo-allow-untested",
                  "--stereo-model", "cheats:make_recording",
                  "--stereo-model", "cheats:make_memoriser?seed=7",
                  "--stereo-json", str(verdicts), *args, env={"RECORD": str(record)})
    assert result.returncode in (0, 1), result.stdout[-3000:]
    # Loading the network runs forward once on a small probe pair: not a suite frame.
    seen = {line for line in record.read_text().split() if line.startswith("64x128:")}
    return seen, _verdicts(verdicts)


# Slow (about two minutes): outside the default suite, which keeps under 15 minutes on two
# cores; .ci/run runs it.
@pytest.mark.slow
def test_each_run_draws_fresh_frames_and_a_seed_reproduces_them(user_dir):
    first, verdicts = _frames_seen(user_dir)
    second, _ = _frames_seen(user_dir)
    assert len(first) == len(second) == 8 and not first & second
    # The memoriser knows the frames of seed 7 only: it fails fresh frames ...
    assert verdicts["cheats:make_memoriser?seed=7", "accuracy"]["verdict"] == "FAIL"
    assert verdicts["cheats:make_recording", "accuracy"]["verdict"] == "PASS"
    seeded, verdicts = _frames_seen(user_dir, "--stereo-seed", "7")
    again, _ = _frames_seen(user_dir, "--stereo-seed", "7")
    assert seeded == again and len(seeded) == 8
    # ... and passes the frames it memorised, which is why no run reuses frames unasked.
    memoriser = verdicts["cheats:make_memoriser?seed=7", "accuracy"]
    assert memoriser["verdict"] == "PASS" and memoriser["figure"] == 0.0
    assert memoriser["seed"] == 7 and memoriser["frames"] == 8
    # A run with only accuracy selected lists the rest as NOT TESTED: not run.
    assert verdicts["cheats:make_recording", "binocular"]["verdict"] == "NOT TESTED"
    assert "did not run" in verdicts["cheats:make_recording", "binocular"]["reason"]


@pytest.mark.parametrize(("option", "message"), [
    (["--stereo-frames", "3"], "ERROR: --stereo-frames 3: at least 5 frames"),
    (["--stereo-size", "64by128"], "ERROR: --stereo-size '64by128': give HxW"),
    (["--stereo-disp", "30:10"], "ERROR: --stereo-disp 30:10: give 0 <= LOW < HIGH"),
    (["--stereo-timeout", "-1"], "ERROR: --stereo-timeout -1.0: give seconds >= 0"),
])
def test_bad_frame_options_are_usage_errors(tmp_path, option, message):
    result = _run(tmp_path, "-m", "matching", *option, timeout=120)
    assert result.returncode == 4
    lines = (result.stderr + result.stdout).strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), lines
