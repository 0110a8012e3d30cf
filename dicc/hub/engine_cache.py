"""The on-disk cache of built graph engines (:mod:`dicc.hub.engines`): what ONNX Runtime or
OpenVINO builds its runner from, kept per machine so that the export and build of a graph
engine are paid once for a model's weights and the versions that take part.

An entry is a folder named by its key, :func:`engine_key`: a sha256 over the model's class, its
config, every tensor of its state_dict, the engine, the precision, the export and calibration
recipe, the model code's source and the versions of the packages that build it. It holds the
runtime's files (``model.onnx``, or ``model.xml`` and ``model.bin``) and ``entry.json``
(what the key covers and the graph's output names). Folder: ``$DICC_CACHE_DIR``, else
``$XDG_CACHE_HOME/dicc/engines``, else ``~/.cache/dicc/engines``.

An entry is written into a temporary folder beside it and renamed into place, so a reader
sees a whole entry or none and two processes storing the same key at once leave one whole
entry; its files get the mode the umask gives new files. Deleting the folder is always safe.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import importlib.metadata
import json
import os
import secrets
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

import dicc.models
from dicc import __version__
from dicc.files import atomic_write
from dicc.models.stereo import StereoModel

ENTRY_FILE = "entry.json"


def cache_root() -> Path:
    """The cache's folder: ``$DICC_CACHE_DIR``, else ``$XDG_CACHE_HOME/dicc/engines``, else
    ``~/.cache/dicc/engines`` (not created here)."""
    if os.environ.get("DICC_CACHE_DIR"):
        return Path(os.environ["DICC_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or "~/.cache"
    return Path(base).expanduser() / "dicc" / "engines"


def versions(packages: Iterable[str]) -> dict[str, str]:
    """The versions of dicc, torch and `packages` (import names), which decide what an export
    and a runtime build give."""
    found = {"dicc": __version__, "torch": torch.__version__}
    for package in packages:
        try:
            found[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            found[package] = str(getattr(importlib.import_module(package), "__version__", "?"))
    return found


@functools.cache
def code_digest() -> str:
    """sha256 of the model code and the engines' own source (dicc/models, dicc/hub/engines.py):
    a checkout whose code changed under the same version number builds its engines again."""
    digest = hashlib.sha256()
    files = sorted(Path(dicc.models.__file__).parent.rglob("*.py"))
    for path in [*files, Path(__file__).with_name("engines.py")]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def engine_key(model: nn.Module, options: Mapping[str, Any], engine: str, precision: str,
               recipe: Mapping[str, Any], packages: Iterable[str]) -> str | None:
    """The key (sha256 hex) of `model` built by `engine` in `precision`, with `options` (the
    config fields the engine sets on its copy) and `recipe` (JSON: the export's example size,
    the calibration); None for a network that is no project model (a user's), whose
    constructor options no key can see: such a model is built every time."""
    if not isinstance(model, StereoModel):
        return None
    kind = type(model)
    head = {"class": f"{kind.__module__}.{kind.__qualname__}",
            "config": {**dataclasses.asdict(model.config), **options}, "engine": engine,
            "precision": precision, "recipe": recipe, "code": code_digest(),
            "versions": versions(packages)}
    digest = hashlib.sha256(json.dumps(head, sort_keys=True, default=str).encode())
    for name, tensor in sorted(model.state_dict().items()):
        value = tensor.detach().cpu().contiguous().reshape(-1)
        digest.update(f"\0{name}\0{value.dtype}\0{tuple(tensor.shape)}\0".encode())
        digest.update(value.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def lookup(key: str) -> tuple[Path, dict[str, Any]] | None:
    """The entry of `key` (its folder and its ``entry.json``), or None where there is none.
    Raises OSError or ValueError for an entry that cannot be read (:func:`discard` it)."""
    folder = cache_root() / key
    if not folder.is_dir():
        return None
    return folder, json.loads((folder / ENTRY_FILE).read_text())


def store(key: str, files: Mapping[str, bytes], entry: Mapping[str, Any]) -> Path:
    """Write `files` (name -> bytes) and `entry` (JSON) as the entry of `key`; its folder.
    Where another process stored the key meanwhile, its entry stays and this one is dropped.
    OSError where the cache's folder cannot be written."""
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    temporary = root / f".{key}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    temporary.mkdir()  # the mode the umask gives, as the files'
    try:
        contents = {**files, ENTRY_FILE: json.dumps(entry, indent=2).encode()}
        for name, data in contents.items():
            atomic_write(temporary / name, lambda handle, data=data: handle.write(data))
        try:
            temporary.rename(root / key)
        except OSError:
            if not (root / key).is_dir():
                raise
    finally:
        shutil.rmtree(temporary, ignore_errors=True)  # nothing left where the rename moved it
    return root / key


def discard(key: str) -> None:
    """Remove the entry of `key` (an unreadable one), moved aside first so that no reader
    meets it half deleted."""
    folder = cache_root() / key
    aside = folder.with_name(f".{key}.{os.getpid()}.{secrets.token_hex(4)}.old")
    try:
        folder.rename(aside)
    except OSError:
        return  # gone already, or replaced by another process
    shutil.rmtree(aside, ignore_errors=True)
