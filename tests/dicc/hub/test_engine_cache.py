"""dicc.hub.engine_cache: a graph engine built once per weights and versions, read back the
next time without an export; keys, damaged and unwritable entries, modes, concurrent stores.

The export is the stand-in of conftest.py (the real one takes a minute); the slow test builds
the real graph of a tiny DICC twice.
"""

from __future__ import annotations

import os

import pytest
import torch

import dicc
from dicc.hub import engine_cache, engines
from dicc.hub.engines import GraphEngine, compile_engine


def _tiny(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return dicc.build_model("dicc-norefine", max_disp=12).eval()


def _pair() -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(3)
    return tuple(torch.rand(1, 3, 48, 96, generator=generator) for _ in range(2))


def _no_export(monkeypatch) -> None:
    monkeypatch.setattr(engines, "export_graph", lambda *a, **k: pytest.fail("exported"))


def test_a_second_build_is_read_from_the_cache_without_exporting(exports, cache_dir,
                                                                  monkeypatch):
    first = compile_engine(_tiny(), "onnxruntime", "fp32")
    assert len(exports) == 1 and isinstance(first, GraphEngine)
    [entry] = [path for path in cache_dir.iterdir()]
    assert sorted(p.name for p in entry.iterdir()) == ["entry.json", "model.onnx"]
    _no_export(monkeypatch)
    second = compile_engine(_tiny(), "onnxruntime", "fp32")  # a fresh model, same weights
    assert second.keys == first.keys == ("disp", "disp_coarse", "cost", "entropy")
    expected, got = first(*_pair()), second(*_pair())
    assert all(torch.equal(expected[key], got[key]) for key in expected)
    assert not [p for p in cache_dir.iterdir() if p.name.startswith(".")]  # no temporaries


def test_other_weights_engines_precisions_and_versions_are_other_keys(monkeypatch):
    model = _tiny()

    def key(net=model, engine="onnxruntime", precision="fp32", calibration=None):
        return engines._cache_key(net, engine, precision, (96, 192), calibration)

    base = key()
    assert base == key(_tiny()) and len(base) == 64
    other = _tiny()
    with torch.no_grad():
        next(other.parameters())[0, 0, 0, 0] += 1e-6
    assert len({base, key(other), key(engine="openvino"), key(precision="int8"),
                key(_tiny().float().requires_grad_(False)),
                key(dicc.build_model("dicc-norefine", max_disp=24))}) == 5
    given = [tuple(a.numpy() for a in _pair())]
    assert key(precision="int8", calibration=given) != key(precision="int8")
    real = engine_cache.versions
    monkeypatch.setattr(engine_cache, "versions",
                        lambda packages: {**real(packages), "onnxruntime": "0.0"})
    assert key() != base
    assert engines._cache_key(torch.nn.Conv2d(3, 1, 3), "onnxruntime", "fp32", (96, 192),
                              None) is None  # a network of the user's own is not kept


def test_a_damaged_entry_is_rebuilt_with_one_warning_line(exports, cache_dir, capsys):
    expected = compile_engine(_tiny(), "onnxruntime", "fp32")(*_pair())
    [entry] = list(cache_dir.iterdir())
    (entry / "model.onnx").write_bytes(b"not a graph")
    capsys.readouterr()
    rebuilt = compile_engine(_tiny(), "onnxruntime", "fp32")
    err = capsys.readouterr().err
    assert len(exports) == 2 and err.count("\n") == 1
    assert err.startswith(f"dicc: warning: the cached onnxruntime engine {entry} cannot be "
                          "read (") and err.endswith("building it again\n")
    assert torch.equal(rebuilt(*_pair())["disp"], expected["disp"])
    (entry / "entry.json").write_text("{")  # the index itself damaged
    compile_engine(_tiny(), "onnxruntime", "fp32")
    assert len(exports) == 3 and "cannot be read (JSONDecodeError" in capsys.readouterr().err
    compile_engine(_tiny(), "onnxruntime", "fp32")
    assert len(exports) == 3  # whole again


def test_entries_follow_the_umask_and_a_second_store_keeps_the_first(cache_dir):
    umask = os.umask(0)
    os.umask(umask)
    folder = engine_cache.store("k" * 64, {"model.onnx": b"first"}, {"keys": ["disp"]})
    assert folder.stat().st_mode & 0o777 == 0o777 & ~umask
    for path in folder.iterdir():
        assert path.stat().st_mode & 0o777 == 0o666 & ~umask, path
    # A second process that built the same key meanwhile: the entry already there stays whole.
    assert engine_cache.store("k" * 64, {"model.onnx": b"second"}, {"keys": []}) == folder
    assert (folder / "model.onnx").read_bytes() == b"first"
    assert [p.name for p in cache_dir.iterdir()] == ["k" * 64]
    engine_cache.discard("k" * 64)
    assert not list(cache_dir.iterdir())


def test_the_cache_folder_and_an_unwritable_one(exports, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DICC_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert engine_cache.cache_root() == tmp_path / "xdg" / "dicc" / "engines"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert engine_cache.cache_root() == tmp_path / "home" / ".cache" / "dicc" / "engines"
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setenv("DICC_CACHE_DIR", str(blocked))
    engine = compile_engine(_tiny(), "onnxruntime", "fp32")  # runs, built again next time
    assert engine(*_pair())["disp"].shape == (1, 48, 96)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot keep the onnxruntime engine" in err
    assert "set DICC_CACHE_DIR to a writable folder" in err
    compile_engine(_tiny(), "onnxruntime", "fp32", cache=False)
    assert len(exports) == 2 and not capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("engine, precision", [("onnxruntime", "int8"), ("openvino", "int8"),
                                               ("openvino", "fp32")])
def test_the_real_graph_of_a_tiny_dicc_is_built_once(engine, precision, cache_dir,
                                                     monkeypatch):
    pytest.importorskip(engine)
    first = compile_engine(_tiny(), engine, precision, (48, 96))
    _no_export(monkeypatch)
    second = compile_engine(_tiny(), engine, precision, (48, 96))
    assert torch.equal(first(*_pair())["disp"], second(*_pair())["disp"])
