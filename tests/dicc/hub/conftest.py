"""The ONNX export replaced by a stand-in graph (the export takes a minute) and a private
engine cache, for the tests of the engine cache and of engine auto."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from dicc.hub import engines


@pytest.fixture
def exports(monkeypatch, stand_in_graph) -> list[tuple[str, ...]]:
    """export_graph replaced by the ``stand_in_graph`` fixture's graph; the list of the
    output keys of each export made."""
    made: list[tuple[str, ...]] = []

    def export(model, keys, example, dynamic=True, opset=engines.DEFAULT_OPSET):
        made.append(tuple(keys))
        return SimpleNamespace(model_proto=stand_in_graph(tuple(keys)))

    monkeypatch.setattr(engines, "export_graph", export)
    return made


@pytest.fixture
def cache_dir(tmp_path, monkeypatch) -> Path:
    """A private engine cache ($DICC_CACHE_DIR), not yet created."""
    folder = tmp_path / "engine-cache"
    monkeypatch.setenv("DICC_CACHE_DIR", str(folder))
    return folder
