"""Turn the ``--model SPEC`` of every tool (eval, predict, report, bench, the suites) into a
ready model. The same specs work everywhere:

1. a shipped name or its tag (:data:`dicc.hub.shipped.SHIPPED`: ``dicc-rds`` or
   ``dicc-unet.rds``), checked to load the architecture it is declared with;
2. a registry name ``name[?k=v&...]`` (``dicc.build_model(name, **options)``, the grammar of
   :mod:`dicc.specs`) with fresh weights. Only models without learnable
   parameters (``ssd``, ``sgbm``) mean anything untrained, so the others are refused unless
   ``allow_untrained`` is set;
3. an existing file or folder: a TorchScript file, an ONNX file, or a checkpoint / run folder
   (``dicc.load_checkpoint``);
4. ``package.module:factory[?k=v&...]``: a user's network (:mod:`dicc.hub.sources`);
5. anything else with a ``/`` or a checkpoint suffix is a checkpoint path (its error says
   what is missing).

A name wins over a file of that name: write ``./NAME`` for the file. Every source, the
project's models included, is wrapped the same way (:func:`wrap_model`): behind
:class:`dicc.hub.contract.StereoAdapter`, its :class:`dicc.hub.contract.Capabilities` read
once. Every tool calls ``loaded(left, right)`` and learns what the model can do from
``loaded.capabilities``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from dicc.errors import ModelStopped, UsageError
from dicc.hub.checkpoint import (
    available_pretrained,
    factory_of,
    load_checkpoint,
    pretrained_path,
    read_sidecar,
)
from dicc.hub.contract import (
    SIGN_OPTION,
    Capabilities,
    StereoAdapter,
    checked_max_disp,
    checked_sign,
    probe_outputs,
)
from dicc.hub.engines import Engine, check_engine, choose_engine, compile_engine
from dicc.hub.shipped import SHIPPED, check_binding, shipped_model
from dicc.hub.sources import (
    ONNX_SUFFIX,
    TORCHSCRIPT_SUFFIXES,
    OnnxNetwork,
    build_from_factory,
    factory_sign,
    is_factory_spec,
    load_torchscript,
)
from dicc.models.layers import count_parameters
from dicc.models.registry import build_model, list_models, model_class
from dicc.models.stereo import CostVolumeModel, StereoModel
from dicc.specs import parse_options, split_options

CHECKPOINT_SUFFIXES = (".safetensors", ".json")
DEFAULT_MAX_DISP = 192  # px: the range of a model whose range is open and never bound


@dataclass(frozen=True)
class Built:
    """A model made ready: ``model`` the network as loaded (a project model, a user's network
    or an engine), ``adapter`` it behind the one call, its ``capabilities`` and ``config``."""

    model: Any
    adapter: StereoAdapter
    capabilities: Capabilities
    config: dict[str, Any]


class LoadedModel:
    """A model ready to infer: ``loaded(left, right)`` on ``device``, (B, 3, H, W) in [0, 1]
    -> the output dict (``disp`` (B, H, W) pixels, and what ``capabilities.outputs`` names).

    ``capabilities`` (:class:`dicc.hub.contract.Capabilities`) is the one place a tool learns
    what the model can do; ``model`` is the network as loaded (its weights, for tools that
    save or export them). A model whose range was neither given nor its own (a registry
    name built fresh, a user's network that declares none) is built at
    :data:`DEFAULT_MAX_DISP` px with its range open: :meth:`bind` makes it at the range of
    the data it is scored on (``evaluate`` gives each dataset's), ``rebuild`` making it at
    a range not seen before and the models made so far kept, so one object scored on two
    datasets gets each its own range.
    """

    def __init__(self, spec: str, name: str, source: str, device: torch.device, built: Built,
                 checkpoint: dict[str, Any] | None = None,
                 rebuild: Callable[[int], Built] | None = None) -> None:
        self.spec = spec  # what the user passed
        self.name = name  # registry name, or the user network's spec / file name
        # checkpoint | pretrained | registry | factory | torchscript | onnx | python | training
        self.source = source
        self.device = device
        self.checkpoint = checkpoint  # the checkpoint's sidecar, where there is one
        self.built = built
        self.rebuild = rebuild
        self._ranges = {built.capabilities.max_disp: built}  # range (px) -> the model made at it

    def __repr__(self) -> str:
        return f"LoadedModel({self.spec!r}, {self.source})"

    def bind(self, max_disp: int) -> LoadedModel:
        """Run an open range at ``max_disp`` pixels from now on (the model made at it the
        first time it is asked for); itself. A range given or the model's own stays."""
        if self.rebuild is not None and max_disp != self.built.capabilities.max_disp:
            if max_disp not in self._ranges:
                self._ranges[max_disp] = self.rebuild(max_disp)
            self.built = self._ranges[max_disp]
        return self

    @property
    def range_open(self) -> bool:
        """Whether the range follows the data (:meth:`bind`), not given nor the model's own."""
        return self.rebuild is not None

    @property
    def model(self) -> Any:
        return self.built.model

    @property
    def is_torch(self) -> bool:
        """Whether :attr:`model` is a torch module: parameters to count and save, operators
        to count. An ONNX graph is not; the classical methods are (without parameters)."""
        return isinstance(self.model, nn.Module)

    @property
    def engine(self) -> str | None:
        """The dicc.hub.engines engine running ``model`` at the range bound now (``torch``,
        ``onnxruntime``, ...); None: the model as loaded."""
        return self.model.engine if isinstance(self.model, Engine) else None

    @property
    def precision(self) -> str | None:
        """The precision of :attr:`engine` (``fp32``, ``int8``, ...); None: the model as
        loaded."""
        return self.model.precision if isinstance(self.model, Engine) else None

    @property
    def capabilities(self) -> Capabilities:
        return self.built.capabilities

    @property
    def config(self) -> dict[str, Any]:
        return self.built.config

    @property
    def max_disp(self) -> int:
        return self.capabilities.max_disp

    @property
    def has_entropy(self) -> bool:
        return self.capabilities.has_entropy

    def __call__(self, left: Tensor, right: Tensor) -> dict[str, Any]:
        """(B, 3, H, W) pair in [0, 1] -> the output dict (:class:`StereoAdapter`)."""
        return self.built.adapter(left, right)


def wrap_model(model: Any, spec: str, source: str, device: torch.device | str, *,
               name: str | None = None, max_disp: int | None = None, sign: int = 1,
               checkpoint: dict[str, Any] | None = None) -> LoadedModel:
    """Any network, the project's or a user's, as a :class:`LoadedModel` in eval mode on
    ``device``: the one wrapping every source goes through. ``max_disp``: its range (px)
    where it declares none; ``sign``: -1 for a network that returns -d."""
    device = torch.device(device)
    return LoadedModel(spec, name or _name_of(model, spec), source, device,
                       _wrap(model, spec, source, device, max_disp, sign), checkpoint)


def _open(spec: str, name: str, source: str, device: torch.device, max_disp: int | None,
          build: Callable[[int], Built]) -> LoadedModel:
    """The model ``build(range)`` makes, at ``max_disp`` px, or at :data:`DEFAULT_MAX_DISP`
    with its range open (``build`` kept to make it again at the range :meth:`bind` gives)."""
    built = build(max_disp or DEFAULT_MAX_DISP)
    # A registry model's or a factory's declared range is the one it was built at.
    fixed = max_disp is not None or (built.adapter.declares_max_disp
                                     and source not in ("registry", "factory"))
    return LoadedModel(spec, name, source, device, built, rebuild=None if fixed else build)


def _name_of(model: Any, spec: str) -> str:
    return model.config.name if isinstance(model, StereoModel) else spec


def _wrap(model: Any, spec: str, source: str, device: torch.device, max_disp: int | None,
          sign: int = 1) -> Built:
    """``model`` on ``device`` in eval mode behind the adapter, its capabilities read once:
    its output keys from one call on a small random pair."""
    if isinstance(model, nn.Module):
        model = model.to(device).eval()
    adapter = StereoAdapter(model, f"--model {spec}", max_disp, sign).to(device).eval()
    try:
        outputs = probe_outputs(adapter, device)
    except (UsageError, ModelStopped):
        raise  # not a disparity, or the network exited or hung: say so now
    except Exception:  # noqa: BLE001 - a network that cannot run at the probe's size still loads
        outputs = frozenset({"disp"})
    capabilities = adapter.capabilities(outputs)
    if isinstance(model, StereoModel):
        config = model.config_dict()
    else:
        config = {"name": _name_of(model, spec), "spec": spec, "source": source,
                  "max_disp": capabilities.max_disp}
    return Built(model, adapter, capabilities, config)


def resolve_model(
    spec: Any,
    max_disp: int | None = None,
    device: torch.device | str = "cpu",
    allow_untrained: bool = False,
    default_max_disp: int | None = None,
    engine: str | None = None,
    precision: str | None = None,
) -> LoadedModel:
    """Build or load the model that ``spec`` names, in eval mode on ``device``; with an
    ``engine`` or a ``precision`` (``dicc eval/predict --engine/--precision``), run by
    :func:`dicc.hub.engines.compile_engine` (engine default ``torch``, precision ``fp32``).
    ``engine="auto"`` without a precision (``dicc eval/predict`` given neither): the graph
    engine ``auto`` picks in fp32 where it picks one (:func:`dicc.hub.engines.choose_engine`),
    else the model as loaded.

    ``spec`` is one of the texts of the module docstring, or a network object itself (a
    ``torch.nn.Module`` or any callable ``net(left, right)``), which is put behind the
    adapter as it is. ``max_disp`` (pixels) overrides a checkpoint's own range (the weights do
    not depend on it for per-shift models; where they do, the mismatch is a UsageError); for
    a model built from scratch, ``None`` means ``default_max_disp``, and ``None`` for both
    leaves the range open: :meth:`LoadedModel.bind` (``evaluate``: the data's range) or
    :data:`DEFAULT_MAX_DISP`.
    """
    device = torch.device(device)
    graph_only = engine == "auto" and precision is None
    if engine is not None or precision is not None:
        engine, precision = engine or "torch", precision or "fp32"
        check_engine(engine, precision)  # before the minutes a model can take to load
    loaded = _resolve(spec, max_disp, default_max_disp, device, allow_untrained)
    return loaded if engine is None else _with_engine(loaded, engine, precision, graph_only)


def _with_engine(loaded: LoadedModel, engine: str, precision: str,
                 graph_only: bool = False) -> LoadedModel:
    """``loaded`` run by ``engine`` in ``precision``, each range it is made at (its range open
    where ``loaded``'s is); ``graph_only``: where ``auto`` picks torch, the model as loaded."""
    def engined(inner: Built) -> Built:
        choice = choose_engine(inner.model, precision) if graph_only else None
        if choice is not None and choice[0] == "torch":
            return inner
        runner = compile_engine(inner.model, engine, precision, choice=choice)
        adapter = StereoAdapter(runner, inner.adapter.label, inner.capabilities.max_disp,
                                inner.adapter.sign).to(loaded.device).eval()
        return Built(runner, adapter, adapter.capabilities(inner.capabilities.outputs),
                     inner.config)

    rebuild = loaded.rebuild
    return LoadedModel(loaded.spec, loaded.name, loaded.source, loaded.device,
                       engined(loaded.built), loaded.checkpoint,
                       None if rebuild is None else lambda max_disp: engined(rebuild(max_disp)))


def _resolve(spec: Any, max_disp: int | None, default_max_disp: int | None,
             device: torch.device, allow_untrained: bool) -> LoadedModel:
    """:func:`resolve_model` before any engine: a checkpoint at ``max_disp`` (None: its own
    range), anything built from scratch at ``max_disp`` or else ``default_max_disp``, its range
    open where both are None and the source has no range of its own."""
    # A checkpoint's own range wins over a default: its weights were trained for it.
    fresh = max_disp or default_max_disp
    if not isinstance(spec, str):
        name = type(spec).__name__
        return _network(name, lambda: spec, "python", fresh, device, name)
    shipped = shipped_model(spec)
    name = spec if shipped is None else shipped.name  # a tag names its shipped name
    if name in available_pretrained():
        check_binding(name, read_sidecar(pretrained_path(name)))
        return _from_checkpoint(spec, pretrained_path(name), "pretrained", max_disp, device)
    if shipped is not None:
        raise UsageError(
            f"pretrained model {spec!r} is not shipped yet: train one with "
            f"`{shipped.recipe}` and pass --model runs/{shipped.name}, or use --model sgbm "
            "or ssd"
        )
    if split_options(spec)[0] in list_models():
        return _from_registry(spec, fresh, device, allow_untrained)
    path = Path(spec).expanduser()
    if path.is_file() and path.suffix.lower() == ONNX_SUFFIX:
        network = OnnxNetwork(path)
        return _network(spec, lambda: network, "onnx", fresh, device, path.name)
    if path.is_file() and path.suffix.lower() in TORCHSCRIPT_SUFFIXES:
        network = load_torchscript(path)
        return _network(spec, lambda: network, "torchscript", fresh, device, path.name)
    if not path.exists() and is_factory_spec(spec):
        return _from_factory(spec, fresh, device)
    if not (path.exists() or path.suffix in CHECKPOINT_SUFFIXES or len(path.parts) > 1):
        raise UsageError(
            f"unknown model {spec!r}: not a shipped name or tag ({', '.join(SHIPPED)}), not a "
            f"registry name ({', '.join(list_models())}), not package.module:factory, and no "
            "file or folder of that name (checkpoint, run folder, TorchScript or .onnx)"
        )
    return _from_checkpoint(spec, spec, "checkpoint", max_disp, device)


def _network(spec: str, make: Callable[[], Any], source: str, max_disp: int | None,
             device: torch.device, name: str, sign: int = 1) -> LoadedModel:
    """The network ``make()`` gives, behind the adapter."""
    return _open(spec, name, source, device, max_disp,
                 lambda chosen: _wrap(make(), spec, source, device, chosen, sign))


def _from_factory(spec: str, max_disp: int | None, device: torch.device) -> LoadedModel:
    """A user's ``package.module:factory`` network (its factory given the range where it
    takes one)."""
    sign = factory_sign(spec)

    def build(chosen: int) -> Built:
        return _wrap(build_from_factory(spec, chosen), spec, "factory", device, chosen, sign)

    return _open(spec, spec, "factory", device, max_disp, build)


def _from_registry(spec: str, max_disp: int | None, device: torch.device,
                   allow_untrained: bool) -> LoadedModel:
    """A registry model ``name[?options]`` with fresh weights (refused with learnable
    weights unless ``allow_untrained``); its options are ``build_model``'s (a ``max_disp``
    among them fixes the range), but for the adapter's ``disp_sign``."""
    name, query = split_options(spec)
    options = parse_options(query or "", f"--model {spec!r}")
    sign = checked_sign(options.pop(SIGN_OPTION, 1), f"--model {spec!r}")
    if "max_disp" in options:
        max_disp = checked_max_disp(options.pop("max_disp"), f"--model {spec!r}: option max_disp")

    def build(chosen: int) -> Built:
        model = build_model(name, **{**options, "max_disp": chosen})
        if count_parameters(model) and not allow_untrained:
            raise UsageError(
                f"model {name!r} has learnable weights and none were given: train it with "
                f"`dicc train --model {name} ...` and pass the checkpoint, or add "
                "--allow-untrained"
            )
        return _wrap(model, spec, "registry", device, None, sign)

    return _open(spec, name, "registry", device, max_disp, build)


def _from_checkpoint(
    spec: str, path, source: str, max_disp: int | None, device: torch.device
) -> LoadedModel:
    """A checkpoint's model, built once for the range asked (``max_disp``; None: its own)."""
    sidecar = read_sidecar(path)
    factory = factory_of(sidecar)
    if factory is None and max_disp is not None:
        _check_range(sidecar, spec, max_disp)
    model = load_checkpoint(path, max_disp=max_disp)
    info = model.checkpoint_info
    if factory is not None:  # a user's network, by its factory, for the range asked
        return wrap_model(model, spec, source, device, name=factory.spec,
                          max_disp=max_disp or factory.max_disp,
                          sign=factory_sign(factory.spec), checkpoint=info)
    return LoadedModel(spec, model.config.name, source, device,
                       _wrap(model, spec, source, device, None), info)


def _check_range(info: dict[str, Any], spec: str, max_disp: int) -> None:
    """Refuse another range for a registry checkpoint whose predictions scale with it."""
    name, trained = info["model"], info.get("options", {}).get("max_disp")
    if max_disp == trained or name not in list_models():
        return  # the same range; or a damaged sidecar, which load_checkpoint names
    if not issubclass(model_class(name), CostVolumeModel):
        # A regression net's output is max_disp * sigmoid(.): another range would rescale
        # every prediction instead of widening a search.
        raise UsageError(
            f"checkpoint {spec} ({name}) predicts disparities up to its trained {trained} px "
            f"and cannot run at --max-disp {max_disp}: drop --max-disp"
        )
