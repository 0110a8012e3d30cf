"""Checkpoints: safetensors weights plus a JSON sidecar that rebuilds the model on its own.

A checkpoint ``NAME`` is two files:

- ``NAME.safetensors``: the model's state dict (parameters and buffers), whose header carries
  the sidecar's JSON as well, so the weights file stands alone (loading trusts the header).
- ``NAME.json``: model name, every architecture option, training config, dataset
  fingerprint, step, metrics, package and torch versions.

The model is a registry name with its options, or a user's network by its factory
(:class:`Factory`: ``package.module:factory``, its options and the ``max_disp`` it was built
for, never one of Python's standard library). Training state for resuming is
``NAME.state.pt`` (plain tensors and containers, read with ``weights_only=True``). Every file
is written to a temporary file and moved into place: a failed write never replaces a good
checkpoint. Why each rule: docs/models.md, "Configs and checkpoints"; the sidecar's fields: README,
"Train".
"""

from __future__ import annotations

import datetime
import io
import json
import math
import sys
import uuid
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load as load_safetensors_bytes
from safetensors.torch import save as save_safetensors_bytes
from torch import nn

from dicc import __version__
from dicc.errors import UsageError
from dicc.files import atomic_write, jsonable, write_json
from dicc.hub.contract import checked_max_disp
from dicc.hub.engines import check_engine, compile_engine
from dicc.hub.sources import build_from_factory, is_factory_spec, parse_factory_spec
from dicc.models.registry import build_model, model_config, model_options, spec_of
from dicc.precisions import default_engine

FORMAT = "dicc-checkpoint/1"
WEIGHTS_SUFFIX = ".safetensors"
SIDECAR_SUFFIX = ".json"
STATE_SUFFIX = ".state.pt"
_HEADER_KEY = "dicc"
_DAMAGED = "the file is damaged or was not written by dicc: retrain, or use another checkpoint"


class NonFiniteWeights(ValueError):
    """Weights that hold NaN or inf, refused by :func:`save_checkpoint` (a diverged run): its
    own class, so that a caller tells it from a write that failed (a UsageError, also a
    ValueError, for a full disk or a folder it cannot write)."""


# ---------------------------------------------------------------------------- model identity


def model_spec(model: nn.Module) -> tuple[str, dict[str, Any]]:
    """(registry name, architecture options) that ``dicc.build_model`` rebuilds `model` from."""
    return spec_of(model)


@dataclass(frozen=True)
class Factory:
    """A user's network as a checkpoint names it: ``spec``, the
    ``package.module:factory[?k=v...]`` that builds it, and ``max_disp``, the range in pixels
    it was built for (passed to the factory when its signature takes ``max_disp``)."""

    spec: str
    max_disp: int

    def identity(self) -> tuple[str, dict[str, Any]]:
        """(``model``, ``options``) of the sidecar: ``package.module:factory`` and the
        spec's options."""
        module, attr, options = parse_factory_spec(self.spec)
        return f"{module}:{attr}", options


def factory_of(sidecar: dict[str, Any]) -> Factory | None:
    """The :class:`Factory` a checkpoint's (checked) sidecar names, None for a registry
    model: the spec is rebuilt from ``model`` and ``options`` (texts in quotes, so that
    :func:`dicc.specs.parse_value` reads each value back as it was)."""
    if not is_factory_spec(sidecar["model"]):
        return None
    items = [f"{key}={_option_text(value)}" for key, value in sidecar.get("options", {}).items()]
    spec = sidecar["model"] + ("?" + "&".join(items) if items else "")
    return Factory(spec, sidecar["max_disp"])


def _option_text(value: Any) -> str:
    """A spec option's value as text that reads back as `value` (bool, int, float, str)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, int | float) else f"'{value}'"


def _stem(path: str | Path) -> Path:
    path = Path(path)
    for suffix in (STATE_SUFFIX, WEIGHTS_SUFFIX, SIDECAR_SUFFIX):
        if path.name.endswith(suffix):
            return path.with_name(path.name[: -len(suffix)])
    return path


def checkpoint_files(path: str | Path) -> tuple[Path, Path]:
    """(weights, sidecar) paths of the checkpoint named by `path` (stem or either file)."""
    stem = _stem(path)
    return stem.with_name(stem.name + WEIGHTS_SUFFIX), stem.with_name(stem.name + SIDECAR_SUFFIX)


# ---------------------------------------------------------------------------- save / load


def _saved_dtype(dtype: torch.dtype | None) -> str | None:
    """``float16`` for torch.float16; None for a model without tensors (ssd, sgbm)."""
    return None if dtype is None else str(dtype).replace("torch.", "")


def save_checkpoint(
    model: nn.Module,
    path: str | Path,
    *,
    step: int = 0,
    metrics: dict[str, Any] | None = None,
    config: dict[str, Any] | None = None,
    dataset: dict[str, Any] | None = None,
    dtype: torch.dtype | None = None,
    extra: dict[str, Any] | None = None,
    factory: Factory | None = None,
) -> Path:
    """Write checkpoint `path` (a stem: ``runs/x/best`` -> best.safetensors + best.json).

    `model` is a registry model, or with `factory` the user's network that factory built
    (the network itself, not its adapter: the weights keep the network's own names).
    `dtype` (e.g. torch.float16 for shipped weights) converts floating tensors on the way
    out; `extra` adds sidecar fields (say, the command and device that trained them).
    Non-finite weights are refused with :class:`NonFiniteWeights`, so a diverged model
    never replaces a good checkpoint. Returns the weights path.
    """
    name, options = model_spec(model) if factory is None else factory.identity()
    built_for = {} if factory is None else {"max_disp": factory.max_disp}
    tensors = {}
    for key, value in model.state_dict().items():
        value = value.detach().cpu()
        if value.is_floating_point():
            if not bool(torch.isfinite(value).all()):
                raise NonFiniteWeights(f"refusing to save {path}: tensor {key} holds NaN or inf")
            if dtype is not None:
                value = value.to(dtype)
        tensors[key] = value.contiguous()
    sidecar = jsonable(
        {
            "format": FORMAT,
            "id": uuid.uuid4().hex,
            "model": name,
            "options": options,
            **built_for,
            "step": step,
            "metrics": metrics or {},
            "config": config or {},
            "dataset": dataset or {},
            "dtype": _saved_dtype(dtype or next((t.dtype for t in tensors.values()), None)),
            "dicc_version": __version__,
            "torch_version": torch.__version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            **(extra or {}),
        }
    )
    payload = save_safetensors_bytes(tensors, metadata={_HEADER_KEY: json.dumps(sidecar)})
    weights, sidecar_path = checkpoint_files(path)
    atomic_write(weights, lambda f: f.write(payload))
    write_json(sidecar_path, sidecar)
    return weights


def read_sidecar(path: str | Path) -> dict[str, Any]:
    """The metadata of checkpoint `path`: the copy in the weights header, else the .json.

    UsageError (one line) when neither can be read, or when it is not what dicc writes
    (:func:`check_sidecar`).
    """
    weights, sidecar = checkpoint_files(resolve(path))
    try:
        with safe_open(str(weights), framework="pt") as handle:
            header = (handle.metadata() or {}).get(_HEADER_KEY)
    except (OSError, SafetensorError) as err:
        raise UsageError(f"{weights} is not a readable safetensors file: {err}") from None
    source = weights if header else sidecar
    try:
        data = json.loads(header) if header else json.loads(sidecar.read_text())
    except FileNotFoundError:
        raise UsageError(
            f"{weights} has no dicc metadata and no {sidecar.name} beside it; "
            "it was not written by dicc, so its model is unknown"
        ) from None
    except OSError as err:
        raise UsageError(f"cannot read {sidecar}: {err.strerror}") from None
    except (ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError, nesting
        raise UsageError(f"checkpoint metadata of {source} is not valid JSON: {err}") from None
    if not isinstance(data, dict) or "model" not in data:
        raise UsageError(f"{source} does not name a model; is it a dicc checkpoint?")
    check_sidecar(data, source)
    return _with_options_it_predates(data)


# The sidecar's schema: field -> (types it may hold, what to call them in a message). Fields
# not named here are free (an older or newer dicc's); `None` is allowed where dicc writes it.
_TEXT, _WHOLE, _NUMBER = (str,), (int,), (int, float)
_FIELDS: dict[str, tuple[tuple[type, ...], str]] = {
    "format": (_TEXT, "a string"), "id": ((str, type(None)), "a string"),
    "model": (_TEXT, "a registry name or package.module:factory (a string)"),
    "options": ((dict,), "a JSON object"), "max_disp": (_WHOLE, "a whole number of pixels"),
    "step": (_WHOLE, "a whole number"), "metrics": ((dict,), "a JSON object"),
    "config": ((dict,), "a JSON object"), "dataset": ((dict, type(None)), "a JSON object"),
    "dtype": ((str, type(None)), "a string"), "dicc_version": (_TEXT, "a string"),
    "torch_version": (_TEXT, "a string"), "created": (_TEXT, "a string"),
    "command": ((str, type(None)), "a string"), "trained_by": (_TEXT, "a string"),
    "total_steps": (_WHOLE, "a whole number"), "train_minutes": (_NUMBER, "a number"),
    "val_curve": ((list,), "a list of JSON objects"), "device": (_TEXT, "a string"),
    "data_command": (_TEXT, "a string"), "train_minutes_note": (_TEXT, "a string"),
    "packed_from": ((dict,), "a JSON object"), "adaptation": ((dict,), "a JSON object"),
    "init_from": ((dict, type(None)), "a JSON object (the record of the base checkpoint)"),
    "spec": ((str, type(None)), "a string"),
}
# JSON nesting deeper than this is refused before anything walks it recursively (json.dumps
# of an 800-deep init_from chain raised RecursionError): the chain's records plus the few
# levels of a dataset fingerprint inside each.
_MAX_DEPTH = 100


def check_sidecar(data: dict[str, Any], source: Path | str) -> None:
    """Refuse (UsageError, one line naming the field) checkpoint metadata `data` read from
    `source` that is valid JSON but not what dicc writes: JSON nested deeper than
    _MAX_DEPTH, a field of another type than :data:`_FIELDS` gives (``val_curve`` entries
    that are not objects, an ``init_from`` that is a string, a ``device`` list...), an
    ``init_from`` chain of more than _MAX_CHAIN bases, a model that is not in the registry,
    or options that its model does not take (:func:`check_options`). Every reader of a
    sidecar (load, --init, pack, report, adapt) goes through here, so none meets them."""
    where = f"checkpoint metadata of {source}"
    if _depth(data) > _MAX_DEPTH:
        raise UsageError(f"{where} nests JSON more than {_MAX_DEPTH} levels deep, which dicc "
                         f"never writes (an init_from chain holds at most {_MAX_CHAIN} bases); "
                         f"{_DAMAGED}")
    _check_fields(data, where, "")
    curve = data.get("val_curve", [])
    if not all(isinstance(point, dict) for point in curve):
        raise UsageError(f"{where}: val_curve must be {_FIELDS['val_curve'][1]}, got "
                         f"{_short(curve)}; {_DAMAGED}")
    adaptation = data.get("adaptation")
    chain = [("init_from", data.get("init_from"))]
    if isinstance(adaptation, dict):
        chain.append(("adaptation.from", adaptation.get("from")))
    for name, record in chain:
        depth = 0
        while record is not None:
            if not isinstance(record, dict):
                raise UsageError(f"{where}: {name} must be {_FIELDS['init_from'][1]}, got "
                                 f"{_short(record)}; {_DAMAGED}")
            depth += 1
            if depth > _MAX_CHAIN:
                raise UsageError(f"{where}: {name} records a chain of more than {_MAX_CHAIN} "
                                 f"base checkpoints, more than dicc writes; {_DAMAGED}")
            _check_fields(record, where, f"{name}.")
            record, name = record.get("init_from"), f"{name}.init_from"
    try:
        if is_factory_spec(data["model"]):
            check_factory(data["model"], data.get("options", {}), data.get("max_disp"))
        else:
            check_options(data["model"], data.get("options", {}))
    except UsageError as err:
        raise UsageError(f"{where}: {err}; {_DAMAGED}") from None


def check_factory(model: str, options: dict[str, Any], max_disp: Any) -> None:
    """UsageError (one line) unless a sidecar's user network is one :class:`Factory` writes:
    ``package.module:factory`` outside Python's standard library, options of identifier
    names with values a spec can hold (a bool, a finite number, a text without ``&``), and
    a ``max_disp``. Nothing is imported: the factory runs only when the model is built."""
    if not is_factory_spec(model) or "?" in model:
        raise UsageError(f"model {_short(model)} is not package.module:factory")
    top = model.split(":")[0].split(".")[0]
    if top in sys.stdlib_module_names:
        raise UsageError(f"model {_short(model)} names a function of Python's standard library, "
                         "not a network's factory")
    for key, value in options.items():
        if not key.isidentifier():
            raise UsageError(f"option name {_short(key)} is not an identifier")
        if isinstance(value, float) and not math.isfinite(value) or not (
                isinstance(value, bool | int | float) or isinstance(value, str)
                and "&" not in value):
            raise UsageError(f"option {key} must be a bool, a finite number or a text without "
                             f"'&', got {_short(value)}")
    if max_disp is None:
        raise UsageError(f"model {_short(model)} is a user's network and no max_disp says the "
                         "range it was built for")
    checked_max_disp(max_disp, "max_disp")


def _check_fields(record: dict[str, Any], where: str, prefix: str) -> None:
    """The types of the :data:`_FIELDS` that `record` holds (a bool is no number)."""
    for key, (types, what) in _FIELDS.items():
        if key not in record:
            continue
        value = record[key]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise UsageError(f"{where}: {prefix}{key} must be {what}, got {_short(value)}; "
                             f"{_DAMAGED}")


def _depth(value: Any) -> int:
    """How deep JSON `value` nests (a scalar: 0), without recursion."""
    deepest, todo = 0, [(value, 0)]
    while todo:
        item, depth = todo.pop()
        if isinstance(item, dict | list):
            deepest = max(deepest, depth + 1)
            if depth + 1 <= _MAX_DEPTH:  # deeper is refused anyway: stop walking
                todo.extend((child, depth + 1)
                            for child in (item.values() if isinstance(item, dict) else item))
    return deepest


def check_options(name: str, options: dict[str, Any]) -> None:
    """UsageError (one line) unless registry model `name` takes every option of `options`
    as JSON writes it: a known option name, the JSON type of its default (an int is a
    float, a bool is neither), a finite number, and a value its config accepts (the
    registry's :func:`~dicc.models.registry.model_config`: ``max_disp`` in range, say).
    Nothing is built: this is what a checkpoint's header may name before its model is."""
    defaults = model_options(name)  # UsageError for an unknown name
    for key, value in options.items():
        if not isinstance(key, str) or not key.isidentifier():  # keeps one line
            raise UsageError(f"option name {_short(key)} is not an identifier")
        if key in defaults and not _same_json_type(value, defaults[key]):
            raise UsageError(f"option {key} must be {type(defaults[key]).__name__}, got "
                             f"{_short(value)}")
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"option {key} must be a finite number, got {value}")
    model_config(name, **options)


# Architecture options whose default changed after checkpoints were written without them: a
# checkpoint that does not name one was saved before the option existed and holds the value
# every model had then (``matching_net``: all DICC checkpoints of dicc 0.1 hold the U-Net).
_BEFORE_OPTION: dict[str, Any] = {"matching_net": "unet"}


def _with_options_it_predates(data: dict[str, Any]) -> dict[str, Any]:
    """`data` with the :data:`_BEFORE_OPTION` values its model takes and its options lack."""
    try:
        takes = model_options(data["model"])
    except UsageError:
        return data  # an unknown model: _build names it
    options = data.get("options", {})
    missing = {k: v for k, v in _BEFORE_OPTION.items() if k in takes and k not in options}
    return {**data, "options": {**options, **missing}} if missing else data


def labelled_data(sidecar: dict[str, Any]) -> dict[str, Any] | None:
    """The dataset fingerprint of the labelled data a checkpoint learned from: its own
    ``dataset``, or, for one that ``dicc adapt`` wrote (whose frames had no labels), its
    base's, as the adaptation recorded it (None where that was not recorded)."""
    adaptation = sidecar.get("adaptation")
    if isinstance(adaptation, dict):
        dataset = (adaptation.get("from") or {}).get("dataset")
    else:
        dataset = sidecar.get("dataset")
    return dataset if isinstance(dataset, dict) else None


# Bases deeper than this in an init_from chain are not followed (a crafted sidecar's nesting).
_MAX_CHAIN = 64


def learned_from(sidecar: dict[str, Any]) -> list[dict[str, Any]]:
    """The dataset fingerprints of all labelled data whose frames a checkpoint's weights
    learned from: :func:`labelled_data`, then those of the weights it started from (the
    ``init_from`` records, nested, of the run or of an adapted checkpoint's base), nearest
    first; the ones not recorded are left out."""
    found = [labelled_data(sidecar)]
    adaptation = sidecar.get("adaptation")
    link = adaptation.get("from") if isinstance(adaptation, dict) else sidecar
    link = link.get("init_from") if isinstance(link, dict) else None
    while isinstance(link, dict) and len(found) <= _MAX_CHAIN:
        found.append(link.get("dataset"))
        link = link.get("init_from")
    return [dataset for dataset in found if isinstance(dataset, dict)]


# Fields of a base checkpoint's sidecar that a checkpoint made from it repeats (origin).
_ORIGIN_FIELDS = ("step", "total_steps", "train_minutes", "device", "data_command", "init_from")


def origin(sidecar: dict[str, Any], spec: str) -> dict[str, Any]:
    """What a checkpoint made from another one (``dicc train --init``, ``dicc adapt``) records
    of it: `spec` (the name or portable path it was given by), its id, the command that made
    it, the labelled data it learned from, its steps, minutes and machine, and, nested, what
    it was made from in turn: a chain of runs stays reproducible from its last sidecar."""
    record = {"spec": spec, "id": sidecar.get("id"),
              "command": sidecar.get("trained_by") or sidecar.get("command"),
              "dataset": labelled_data(sidecar)}
    record.update((key, sidecar[key]) for key in _ORIGIN_FIELDS if key in sidecar)
    if isinstance(record.get("init_from"), dict):
        record["init_from"] = _cut_chain(record["init_from"], _MAX_CHAIN - 1)
    return record


def _cut_chain(first: dict[str, Any], keep: int) -> dict[str, Any]:
    """The init_from record `first` with at most `keep` records in its chain (itself
    included): the oldest bases are left out, and the last record kept says so
    (``earlier_bases_left_out``), so that a chain of --init runs never grows past what
    :func:`check_sidecar` reads."""
    records, link = [], first
    while isinstance(link, dict) and len(records) < keep:
        records.append({key: value for key, value in link.items() if key != "init_from"})
        link = link.get("init_from")
    if link is not None:
        records[-1]["earlier_bases_left_out"] = True
    for parent, child in zip(records, records[1:], strict=False):
        parent["init_from"] = child
    return records[0]


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to `limit` characters, so that a crafted value keeps one line."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def read_weights(path: str | Path) -> dict[str, torch.Tensor]:
    """The tensors of checkpoint `path`, on the CPU.

    A floating tensor holding NaN or inf is a UsageError naming the first one: such weights
    only ever come from a diverged run or a damaged file, and would turn every prediction,
    score and fine-tuning run into NaN far from the cause.
    """
    weights, _ = checkpoint_files(resolve(path))
    try:
        state = load_safetensors_bytes(weights.read_bytes())
    except (OSError, SafetensorError) as err:
        raise UsageError(f"{weights} is not a readable safetensors file: {err}") from None
    for key, value in state.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise UsageError(f"{weights}: tensor {key} holds NaN or inf (a diverged run or a "
                             "damaged file): retrain it, or use another checkpoint")
    return state


def resolve(path: str | Path) -> Path:
    """The checkpoint stem that `path` names: a stem, either file, or a run folder (its
    ``best``, else its ``last``). UsageError when there is none, or when `path` is empty
    (which Path would read as the current folder)."""
    if isinstance(path, str) and not path.strip():
        raise UsageError(f"the model spec is empty ({path!r}): name a checkpoint, a run "
                         "folder, a shipped name or a registry name")
    path = Path(path)
    if path.is_dir():
        for name in ("best", "last"):
            if (path / (name + WEIGHTS_SUFFIX)).is_file():
                return path / name
        raise UsageError(f"{path} holds no checkpoint (best.safetensors or last.safetensors)")
    weights, _ = checkpoint_files(path)
    if not weights.is_file():
        raise UsageError(f"no checkpoint at {path}: expected {weights}")
    return _stem(path)


def model_files(spec: Any) -> list[Path]:
    """The files that model spec `spec` reads, so that a command can keep its outputs off
    them (:func:`dicc.files.refuse_onto_inputs`): a shipped name's or a checkpoint's weights
    and sidecar (a run folder's ``best`` and ``last``), any other file as it is (TorchScript,
    ONNX); none for registry names, user factories and network objects. Files that do not
    exist are listed too, and left out by the rule."""
    if not isinstance(spec, str) or not spec.strip():
        return []
    if spec in available_pretrained():
        return list(checkpoint_files(pretrained_path(spec)))
    path = Path(spec).expanduser()
    if path.is_dir():
        return [file for stem in ("best", "last") for file in checkpoint_files(path / stem)]
    weights, sidecar = checkpoint_files(path)
    return [weights, sidecar] if weights.is_file() or path != _stem(path) else [path]


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu",
                    precision: str | None = None, max_disp: int | None = None,
                    engine: str | None = None) -> nn.Module:
    """Rebuild the model of checkpoint `path` from its metadata alone and load its weights.

    `path` is a checkpoint stem, its ``.safetensors`` or ``.json``, or a run folder. The model
    is returned in eval mode on `device`, with the metadata as ``model.checkpoint_info``.
    `precision` None: the model itself, trainable, as it was saved. A precision (``fp32``,
    ``bf16``, ``int8``, ``fp16`` on CUDA): the inference model of dicc.hub.engines run by
    `engine` (default ``$DICC_ENGINE``, else ``auto``: the fastest measured engine of that
    precision for this model, :func:`dicc.hub.engines.choose_engine`, saying so on stderr;
    ``engine="torch"``: inference mode, that precision's autocast, chunked matching, the fast
    Matching Net), whose plain ``model(left, right)`` returns the same output dict in
    float32; ``model.engine`` and ``model.precision`` say which.
    `max_disp`: the range in pixels to build the model for (a registry model's ``max_disp``
    option, a user's network's factory ``max_disp``; default the one it was saved at), where
    its weights fit: the model is built once, for that range.
    """
    if precision is not None or engine is not None:
        engine, precision = engine or default_engine(), precision or "fp32"
        check_engine(engine, precision)  # before the model is built
        return compile_engine(load_checkpoint(path, device, max_disp=max_disp), engine,
                              precision)
    info = read_sidecar(path)
    weights, _ = checkpoint_files(resolve(path))
    factory = factory_of(info)
    if factory is None:
        options = info.get("options", {})
        model = _build(info["model"], options if max_disp is None else
                       {**options, "max_disp": max_disp}, weights)
    else:
        model = _build_network(Factory(factory.spec, max_disp or factory.max_disp), weights)
    state = read_weights(path)
    problems = state_mismatch(model, state)
    if problems:
        raise UsageError(
            f"checkpoint {weights} does not fit the model it names ({info['model']}): "
            f"{problems}; {_DAMAGED}"
        )
    model.load_state_dict(state)
    model.checkpoint_info = info
    return model.to(device).eval()


def _build(name: str, options: dict[str, Any], weights: Path) -> nn.Module:
    """``build_model(name, **options)`` from the header of `weights`; UsageError naming the
    file when the header's model cannot be built (unknown name or option, an option of
    another JSON type than its default, a value the model's config refuses)."""
    try:
        check_options(name, options)
        return build_model(name, **options)
    except UsageError as err:
        raise UsageError(f"checkpoint {weights} names a model that cannot be built: {err}; "
                         f"{_DAMAGED}") from None


def _build_network(factory: Factory, weights: Path) -> nn.Module:
    """The user's network of `factory`, fresh from its factory, for the weights of `weights`;
    UsageError naming the checkpoint when its module cannot be imported (put it on
    PYTHONPATH) or the factory's network is no ``torch.nn.Module``."""
    where = f"checkpoint {weights} holds a network of {factory.spec}"
    try:
        network = build_from_factory(factory.spec, factory.max_disp)
    except UsageError as err:
        raise UsageError(f"{where}: {err}") from None
    if not isinstance(network, nn.Module):
        raise UsageError(f"{where}, whose factory now returns a {type(network).__name__}, not "
                         "the torch.nn.Module its weights belong to")
    return network


def _same_json_type(value: Any, default: Any) -> bool:
    """Whether `value` has the JSON type of `default` (an int is a float; a bool is neither)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(default, bool) and isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, int | float)
    return isinstance(value, type(default))


# ---------------------------------------------------------------------------- shipped weights


def _weights_dir():
    return resources.files("dicc") / "weights"


def available_pretrained() -> list[str]:
    """Names of the checkpoints shipped in dicc/weights/."""
    folder = _weights_dir()
    if not folder.is_dir():
        return []
    return sorted(
        entry.name[: -len(WEIGHTS_SUFFIX)]
        for entry in folder.iterdir()
        if entry.name.endswith(WEIGHTS_SUFFIX)
    )


def pretrained_path(name: str) -> Path:
    """The stem of shipped checkpoint `name`; UsageError listing the shipped ones if absent."""
    if name not in available_pretrained():
        shipped = ", ".join(available_pretrained()) or "none in this installation"
        raise UsageError(f"no pretrained checkpoint named {name!r}; available: {shipped}")
    with resources.as_file(_weights_dir() / (name + WEIGHTS_SUFFIX)) as weights:
        return _stem(weights)


def load_pretrained(name: str, device: str | torch.device = "cpu",
                    precision: str | None = None, engine: str | None = None) -> nn.Module:
    """A checkpoint shipped with the package, by name (``dicc-rds``, ``regression-photo``...);
    `precision` and `engine` as in :func:`load_checkpoint` (``precision="fp32"``: the fastest
    measured path of that precision)."""
    return load_checkpoint(pretrained_path(name), device, precision, engine=engine)


# ---------------------------------------------------------------------------- fine-tuning


def _kind(tensor: torch.Tensor) -> str:
    """What a tensor's values mean, whatever their width: float16 weights fit a float32 model,
    integers do not."""
    if tensor.is_floating_point():
        return "float"
    if tensor.is_complex():
        return "complex"
    return "bool" if tensor.dtype == torch.bool else "int"


def _fits(own: torch.Tensor, theirs: torch.Tensor) -> bool:
    """Whether `theirs` can replace model tensor `own`: same shape, same kind of dtype."""
    return own.shape == theirs.shape and _kind(own) == _kind(theirs)


def state_mismatch(model: nn.Module, state: dict[str, torch.Tensor], limit: int = 4) -> str:
    """One line naming the tensors where `state` and `model` disagree, or "" if they fit."""
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shared = [k for k in own if k in state]
    shapes = [
        f"{k} (model {list(own[k].shape)}, checkpoint {list(state[k].shape)})"
        for k in shared
        if own[k].shape != state[k].shape
    ]
    dtypes = [
        f"{k} (model {_dtype_name(own[k])}, checkpoint {_dtype_name(state[k])})"
        for k in shared
        if _kind(own[k]) != _kind(state[k])
    ]
    parts = []
    groups = (("shape differs", shapes), ("dtype differs", dtypes), ("missing", missing),
              ("unexpected", unexpected))
    for label, keys in groups:
        if keys:
            more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
            parts.append(f"{len(keys)} {label}: {', '.join(keys[:limit])}{more}")
    return "; ".join(parts)


def _dtype_name(tensor: torch.Tensor) -> str:
    return str(tensor.dtype).replace("torch.", "")


def named_stem(source: str) -> Path:
    """The stem of `source` as ``--init`` takes it: a shipped name, else a checkpoint path or
    run folder (:func:`resolve`)."""
    return pretrained_path(source) if source in available_pretrained() else resolve(source)


def init_from(model: nn.Module, source: str, strict: bool = True,
              factory: Factory | None = None) -> str:
    """Load the weights of `source` (checkpoint path, run folder or shipped name) into `model`.

    Strict: any tensor that is missing, unexpected, of another shape or of another kind of
    dtype (integers for floats) is a UsageError that names them; NaN or inf weights are
    refused either way. Not strict: the tensors that fit are loaded and the rest keep their
    values. `factory`: the one that built `model`, a user's network (None: a registry
    model). Returns a one-line note of what was loaded.
    """
    stem = named_stem(source)
    info = read_sidecar(stem)
    state = read_weights(stem)
    problems = state_mismatch(model, state)
    name, options = model_spec(model) if factory is None else (factory.spec, {})
    if problems and strict:
        raise UsageError(
            f"--init {source} ({info['model']}) does not fit model {name}: {problems}; "
            f"{_same_architecture_hint(info, options)}, or set init_strict=false"
        )
    own = model.state_dict()
    fitting = {k: v for k, v in state.items() if k in own and _fits(own[k], v)}
    if not fitting:
        raise UsageError(f"--init {source}: no tensor of it fits model {name}")
    model.load_state_dict(fitting, strict=False)
    note = f"initialised {len(fitting)}/{len(own)} tensors from {stem} ({info['model']})"
    return note + (f"; kept fresh: {problems}" if problems else "")


def _same_architecture_hint(info: dict[str, Any], options: dict[str, Any]) -> str:
    """How to build the architecture of checkpoint `info` when it differs in its Matching
    Net from the model of `options` (a DICC of dicc 0.1 into today's default), else the
    general advice."""
    theirs = info.get("options", {}).get("matching_net")
    mine = options.get("matching_net")
    if theirs and mine and theirs != mine:
        return (f"it holds the {theirs!r} Matching Net and the model the {mine!r}: train "
                f"--model dicc-{theirs} (or --set model_options.matching_net={theirs})")
    return "use a checkpoint of the same architecture"


# ---------------------------------------------------------------------------- training state


def save_state(path: str | Path, state: dict[str, Any]) -> Path:
    """Atomically write a resume state (plain tensors, numbers, strings, containers)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return atomic_write(path, lambda f: f.write(buffer.getvalue()))


def load_state(path: str | Path) -> dict[str, Any]:
    """A resume state written by :func:`save_state`, loaded with ``weights_only=True``."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise UsageError(f"no resume state at {path}; was the run started by dicc train?") from None
    except Exception as err:  # noqa: BLE001 - any unpickling failure means a bad file
        raise UsageError(f"resume state {path} cannot be read: {err}") from None
