"""The metadata of the shipped checkpoints: it records what reproduces the run (relative names,
the data's fingerprint), never a path of the machine that trained it, and the weights' header
and the JSON sidecar say the same."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from safetensors import safe_open

from dicc.hub.checkpoint import available_pretrained, checkpoint_files, pretrained_path

SHIPPED = available_pretrained()
README = Path(__file__).resolve().parents[3] / "README.md"


def _strings(value) -> list[str]:
    """Every string in a JSON value, keys included."""
    if isinstance(value, dict):
        return [s for k, v in value.items() for s in (k, *_strings(v))]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    return [value] if isinstance(value, str) else []


def _metadata(name: str) -> tuple[dict, dict]:
    """(header, sidecar) of shipped checkpoint `name`."""
    weights, sidecar = checkpoint_files(pretrained_path(name))
    with safe_open(str(weights), framework="pt") as handle:
        header = json.loads(handle.metadata()["dicc"])
    return header, json.loads(sidecar.read_text())


def test_checkpoints_are_shipped():
    assert SHIPPED


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_metadata_holds_no_absolute_path(name):
    for where, data in zip(("header", "sidecar"), _metadata(name), strict=True):
        absolute = [s for s in _strings(data) if s.startswith(("/", "~"))]
        assert not absolute, f"{name} {where} records paths of the training machine: {absolute}"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_header_and_sidecar_agree(name):
    header, sidecar = _metadata(name)
    assert header == sidecar
    # What reproduces the run: the data's fingerprint and the command that trained it.
    assert {"bytes", "sha256_head", "params"} <= set(header["dataset"])
    assert header["trained_by"].startswith("dicc train ")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_sidecar_says_how_long_it_trained(name):
    # The training issue's sidecar contract: command, data fingerprint (above), steps and the
    # minutes of training steps, with what the clock was shared with.
    header, _ = _metadata(name)
    assert 0 < header["step"] <= header["total_steps"] == header["config"]["steps"]
    assert header["train_minutes"] > 0 and header["train_minutes_note"]
    assert header["device"]  # minutes mean little without the machine they were counted on
    if header["config"]["init"]:  # a fine-tune: how its starting weights were made, too
        base = header["init_from"]
        assert base["command"].startswith("dicc train ") and base["train_minutes"] > 0
        assert {"bytes", "sha256_head", "params"} <= set(base["dataset"])


def test_readme_table_lists_every_shipped_checkpoint():
    # The training issue: the README's table of shipped checkpoints lists them all, and
    # nothing that is not shipped.
    section = README.read_text(encoding="utf-8").split("### Shipped checkpoints", 1)[1]
    section = section.split("\n#", 1)[0]
    listed = re.findall(r"^\| `([a-z0-9-]+)` \|", section, flags=re.MULTILINE)
    assert sorted(listed) == sorted(SHIPPED)
