"""The models of a generalization report: which are available, what each was trained on,
and each one built for the disparity range of the data it is scored on.

A model that the project knows but that is not shipped yet is kept as an entry with the
command that makes it, so that the report lists it as "not available" instead of failing; a
name or path that means nothing is a UsageError, as in ``dicc eval``. A model whose own code
fails to load (a user's factory or module raises or exits) is kept too, not available, with
its ``failure`` saying why: a report is never lost to one model.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import torch

from dicc.datasets.registry import list_datasets
from dicc.errors import ModelError, UsageError
from dicc.hub.checkpoint import available_pretrained, labelled_data
from dicc.hub.resolve import LoadedModel, resolve_model
from dicc.hub.shipped import SHIPPED, shipped_model
from dicc.hub.sources import is_factory_spec

USER_SOURCES = ("factory", "torchscript", "onnx", "python")
REFERENCE_MODELS = ("ssd", "sgbm")  # no training data: the anchors of every table
# What a model was trained on: the keys the report reads from a checkpoint's data fingerprint
# and takes from --trained-on (beside the names of the datasets), and how its tables say them.
TRAINING_DOMAINS = {
    "rds": "RDS (random dots)", "rds-random": "RDS, statistics drawn per frame",
    "photo": "photo texture", "photo2": "photo2 texture (more photos, procedural)",
    "mix": "dots and photos, statistics drawn per frame",
    "photo-mix": "photo textures drawn per frame", "nothing": "nothing (no learning)",
    "unknown": "unknown",
}
DOT_DOMAINS = ("rds", "rds-random", "mix")  # training domains with labelled random dots
TRAINED_ON_ITEM = re.compile(r"(?P<key>[A-Za-z0-9_-]+)(?: \((?P<note>.+)\))?")
CURVE_FLAT = 0.05  # a last change of validation EPE within 5 % either way: a flat curve


@dataclass
class Entry:
    """One model of the report. ``loaded`` is None when it is not available, and then
    ``missing`` says how to get it. ``trained_on``: ``rds`` (random dots), ``rds-random``
    (random dots, statistics drawn per frame), ``photo``, ``photo2`` (rdsgen's textures),
    ``mix``, ``photo-mix`` (textures drawn per frame), ``nothing`` (SSD, SGBM), another
    dataset's name, or ``unknown``; ``train_params``: the rdsgen parameters of its training
    data; ``adapted_on``: the domain of the frames ``dicc adapt`` updated it on without labels
    ("" if none)."""

    spec: str
    loaded: LoadedModel | None = None
    missing: str | None = None
    trained_on: str = "unknown"
    train_params: dict[str, Any] | None = None
    label: str = ""  # the row name (--model-label); the spec when empty
    adapted_on: str = ""
    trained_note: str = ""  # the note of --trained-on 'SPEC=KEY (NOTE)'
    failure: ModelError | None = None  # the first error of its code (at load or on a frame)
    stopped: bool = False  # its code stopped the run (sys.exit, --model-timeout): not called
    _built: dict[int, tuple[LoadedModel, str]] = field(default_factory=dict, repr=False)

    @property
    def shown(self) -> str:
        """How tables and figures name the model."""
        return self.label or self.spec

    @property
    def available(self) -> bool:
        return self.loaded is not None

    @property
    def parameters(self) -> int:
        """Learnable parameters (0 for classical methods)."""
        if not self.loaded.is_torch:
            return 0
        return sum(p.numel() for p in self.loaded.model.parameters())

    def at(self, max_disp: int) -> tuple[LoadedModel, str]:
        """The model built for disparities up to ``max_disp`` pixels, and a note when it had
        to keep its own range instead.

        Cost-volume models and SGBM search any range with the same weights. A regression
        network's range is fixed by its output scale (max_disp * sigmoid), so it keeps the
        one it was trained with.
        """
        if max_disp not in self._built:
            self._built[max_disp] = self._build(max_disp)
        return self._built[max_disp]

    def _build(self, max_disp: int) -> tuple[LoadedModel, str]:
        own = self.loaded
        if max_disp == own.max_disp:
            return own, ""
        if own.source in ("checkpoint", "pretrained") and not own.has_entropy:
            return own, f"kept its trained range of {own.max_disp} px"
        try:
            return resolve_model(self.spec, max_disp, own.device, allow_untrained=True), ""
        except UsageError as err:
            return own, f"kept its range of {own.max_disp} px ({err})"


def default_specs() -> list[str]:
    """Every model the project ships or plans to ship (by name), then SSD and SGBM; the
    zoo's networks (trained at a shared budget, ``zoo-*``) only when named, being many."""
    return [*(name for name, model in SHIPPED.items() if not model.budget), *REFERENCE_MODELS]


def training_keys() -> list[str]:
    """The training domains ``--trained-on`` takes: :data:`TRAINING_DOMAINS`, then the names
    of the datasets (``sceneflow``, ``kitti2015``, ...)."""
    return [*TRAINING_DOMAINS, *(name for name in list_datasets() if name not in TRAINING_DOMAINS)]


def parse_trained_on(texts: dict[str, str]) -> dict[str, tuple[str, str]]:
    """``--trained-on`` texts by spec (``KEY`` or ``KEY (NOTE)``) -> {spec: (KEY, NOTE)}; a
    KEY that is not one of :func:`training_keys` is a UsageError that lists them, since the
    key decides the protocol table a model stands in (random dots or zero-shot)."""
    parsed = {}
    for spec, text in texts.items():
        match = TRAINED_ON_ITEM.fullmatch(text)
        if match is None or match["key"] not in training_keys():
            raise UsageError(f"--trained-on {spec + '=' + text!r}: {text!r} is no training domain; "
                             f"write KEY or 'KEY (note)', KEY one of {', '.join(training_keys())}")
        parsed[spec] = (match["key"], match["note"] or "")
    return parsed


def build_entries(specs: list[str], device: torch.device, labels: dict[str, str] | None = None,
                  trained: dict[str, tuple[str, str]] | None = None,
                  allow_untrained: bool = False) -> list[Entry]:
    """Resolve ``specs`` (duplicates dropped). UsageError for a name or path that is not a
    model; a known but unshipped name becomes an unavailable entry, and so does a model whose
    code fails to load (its ``failure``). ``labels`` (spec -> text) name a model's row,
    ``trained`` (spec -> (key, note), :func:`parse_trained_on`) what it was trained on;
    ``allow_untrained``: a registry model with learnable weights is built fresh."""
    labels, trained = labels or {}, trained or {}
    shipped = set(available_pretrained())
    entries = []
    for spec in dict.fromkeys(specs):
        planned = shipped_model(spec)
        if planned is not None and planned.name not in shipped:
            how = (f"not shipped yet: train it with `{planned.recipe}` and pass "
                   f"--models runs/{planned.name}")
            entries.append(Entry(spec, missing=how, trained_on=planned.trained_on,
                                 label=labels.get(spec, "")))
            continue
        key, note = trained.get(spec, (None, ""))
        try:
            loaded = resolve_model(spec, None, device, allow_untrained)
        except ModelError as err:
            entries.append(Entry(spec, missing=f"its code failed: {err}", trained_on=key or
                                 "unknown", label=labels.get(spec, ""), trained_note=note,
                                 failure=err, stopped=True))
            continue
        trained_on, params = training_data(loaded)
        entries.append(Entry(spec, loaded, trained_on=key or trained_on, train_params=params,
                             label=labels.get(spec, ""), adapted_on=adaptation_data(loaded),
                             trained_note=note))
    return entries


def is_users(loaded: LoadedModel) -> bool:
    """Whether ``loaded`` is a user's network (by ``package.module:factory``, a file, an
    object) or a checkpoint of one (its sidecar names its factory), not one of the project's
    models: the report holds the project's own targets to the project's models only."""
    sidecar = loaded.checkpoint if isinstance(loaded.checkpoint, dict) else {}
    return loaded.source in USER_SOURCES or is_factory_spec(str(sidecar.get("model", "")))


def weights_text(entry: Entry) -> str:
    """Where ``entry``'s weights come from, for the Models table: a checkpoint (and the range
    it was trained for), a user's network as it loads (its own weights), fresh weights of a
    project model, or none (SSD, SGBM)."""
    loaded = entry.loaded
    if loaded.checkpoint is not None:
        shipped = shipped_model(loaded.spec) if loaded.source == "pretrained" else None
        whose = (" of a user's network" if is_users(loaded)
                 else f" ({shipped.tag})" if shipped is not None else "")
        return f"{loaded.source}{whose}, trained for disparities up to {loaded.max_disp} px"
    if loaded.source in ("torchscript", "onnx"):
        return f"a user's network ({loaded.source} file, with the weights it holds)"
    if loaded.source in USER_SOURCES:
        held = (f"its own weights ({entry.parameters:,} parameters)" if entry.parameters
                else "no learnable parameters")
        return f"a user's network ({loaded.source}) with {held}"
    if entry.parameters:
        return "fresh weights (untrained)"
    return "no weights: searches the disparity range of each domain"


def training_data(loaded: LoadedModel) -> tuple[str, dict[str, Any] | None]:
    """(domain name, rdsgen parameters or None) of the data ``loaded`` was trained on,
    read from its checkpoint's dataset fingerprint; for an adapted checkpoint, from its base's
    (the adaptation's own frames had no labels: adaptation_data names them)."""
    if loaded.source in USER_SOURCES:
        return "unknown", None  # a user's network: --trained-on says what it learned from
    if loaded.checkpoint is None:
        return "nothing", None
    return _domain(labelled_data(loaded.checkpoint))


def training_budget(loaded: LoadedModel) -> str:
    """What training ``loaded``'s checkpoint records: steps, the step its weights come from
    when that is not the last, minutes of training steps and precision. A cross-domain table
    compares methods only where these agree, so the report prints them beside the scores.
    For a run started from other weights (``--init``), theirs after "from"; for an adapted
    checkpoint: its adaptation's steps; for a user's network: "unknown"; without a checkpoint
    (SSD, SGBM): "none"."""
    sidecar = loaded.checkpoint
    if loaded.source in USER_SOURCES:
        return "unknown"
    if not isinstance(sidecar, dict):
        return "none"
    adapted = isinstance(sidecar.get("adaptation"), dict)
    step = sidecar.get("step")
    total = sidecar.get("total_steps") or step
    steps, minutes = _steps_and_minutes(sidecar)
    parts = [steps]
    if step is not None and step != total:  # a step means a total (total_steps or step)
        parts.append(f"weights of step {step}")
    parts.append(minutes)
    precision = (sidecar.get("config") or {}).get("precision")
    if precision and not adapted:
        parts.append(str(precision))
    base = sidecar.get("init_from")
    if isinstance(base, dict):  # the steps before these count in a comparison of budgets
        parts.append(f"from {_base_budget(base)}")
    text = ", ".join(parts)
    return f"adapted without labels: {text}" if adapted else text


def _steps_and_minutes(record: dict[str, Any]) -> tuple[str, str]:
    """("N steps", "M min") of a sidecar or an ``init_from`` record: its total steps (its step
    where no total is recorded) and minutes of training steps, or what is not recorded."""
    total, minutes = record.get("total_steps") or record.get("step"), record.get("train_minutes")
    return (f"{total} steps" if total is not None else "steps not recorded",
            f"{minutes:.1f} min" if isinstance(minutes, (int, float)) else "minutes not recorded")


def _base_budget(base: dict[str, Any]) -> str:
    """The training of a checkpoint's ``--init`` weights, from its ``init_from`` record."""
    return f"{base.get('spec') or 'another checkpoint'} ({', '.join(_steps_and_minutes(base))})"


def learning_curve(sidecar: dict[str, Any] | None, points: int = 3) -> str:
    """The last ``points`` validations of the run that made a checkpoint (its sidecar's
    ``val_curve``, validation EPE on the run's own validation frames) and their trend: the
    last change of EPE beyond :data:`CURVE_FLAT` either way is "still falling" or "rising",
    within it "flat". "not recorded" for checkpoints made before the curve was kept (and for
    models without a checkpoint: "–")."""
    if not isinstance(sidecar, dict):
        return "–"
    curve = [p for p in sidecar.get("val_curve") or [] if isinstance(p.get("epe"), (int, float))]
    if not curve:
        return "not recorded"
    last = curve[-points:]
    steps = (f"step {last[0]['step']}" if len(last) == 1
             else f"steps {last[0]['step']}-{last[-1]['step']}")
    text = " → ".join(f"{p['epe']:.2f}" for p in last) + f" ({steps})"
    if len(curve) < 2:
        return f"{text}: one validation"
    change = curve[-1]["epe"] / curve[-2]["epe"] - 1 if curve[-2]["epe"] > 0 else math.nan
    trend = ("still falling" if change < -CURVE_FLAT else "rising" if change > CURVE_FLAT
             else "flat")
    return f"{text}: {trend}, {change:+.0%} at the last"


def adaptation_data(loaded: LoadedModel) -> str:
    """Domain name of the frames that ``dicc adapt`` updated ``loaded`` on ("" if none)."""
    sidecar = loaded.checkpoint or {}
    return _domain(sidecar.get("dataset"))[0] if isinstance(sidecar.get("adaptation"), dict) else ""


def _domain(dataset: Any) -> tuple[str, dict[str, Any] | None]:
    """(domain name, rdsgen parameters or None) of a checkpoint's dataset fingerprint.

    An rdsgen file names its domain by its texture: ``rds`` (dots, one statistic for every
    frame), ``rds-random`` (dots, statistics drawn per frame: ``rdsgen --preset robust``),
    ``photo``, ``photo2``; when the texture itself is drawn per frame, ``mix`` (dots among
    them) or ``photo-mix`` (photo textures only)."""
    dataset = dataset if isinstance(dataset, dict) else {}
    params = dataset.get("params")
    if not isinstance(params, dict) or "texture" not in params:
        return dataset.get("name") or "unknown", None
    vary = params.get("vary") if isinstance(params.get("vary"), dict) else {}
    drawn = vary.get("texture")
    textures = set(next(iter(drawn.values()))) if isinstance(drawn, dict) and drawn else set()
    textures = textures or {params["texture"]}
    if len(textures) > 1:
        return ("mix" if "dots" in textures else "photo-mix"), params
    texture = textures.pop()
    if texture == "dots":
        return ("rds-random" if vary else "rds"), params
    return str(texture), params


def saw_dots(trained_on: str) -> bool:
    """Whether a model trained on domain ``trained_on`` (see :func:`training_data`) was shown
    random dots with labels: protocol 1's models rather than zero-shot ones."""
    return trained_on in DOT_DOMAINS
