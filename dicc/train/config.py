"""`TrainConfig`: every setting of a training run, from defaults, a file and the command line.

Precedence, lowest first: the defaults below, a config file (TOML; YAML when PyYAML is
installed; JSON), explicit command-line flags, then ``--set key=value`` overrides. A run folder
keeps the resolved config as ``config.toml``, which loads back as a config file.

Values given as text (``--set lr=3e-4``, ``--set crop=[96,192]``,
``--set model_options.refine_channels=32``) are parsed as TOML values, falling back to a plain
string, and then checked against the field's type.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from dicc.errors import UsageError
from dicc.precisions import check_precision

SCHEDULES = ("constant", "step", "cosine", "onecycle")
# Seeds of initialisation, data order and augmentation: below 2**62, room for the epoch.
MAX_SEED = 2**62


@dataclass
class TrainConfig:
    """One training run. Steps count optimizer updates; ``batch_size`` is per process."""

    # What to train, on what. `data`/`val_data` are dataset specs ("kitti2015:/path",
    # a plain *.h5 file means RDS). val_data "" evaluates on `data`'s `val_split`,
    # "none" turns evaluation off. max_disp None (not set) takes the training data's own range
    # (the RDS file's, 192 for SceneFlow and KITTI, 48 for ETH3D) rounded up to a multiple of
    # 3. "Not set" is None in every config of the project; a count of 0 means none.
    model: str = "dicc"
    model_options: dict[str, Any] = field(default_factory=dict)
    max_disp: int | None = None
    data: str = ""
    data_options: dict[str, Any] = field(default_factory=dict)
    train_split: str = "train"
    val_data: str = ""
    val_split: str = "test"
    out: str = "runs/train"
    # Fine-tuning: start from these weights (a checkpoint path or a shipped name). With
    # init_strict false, tensors missing from it or of another shape keep their fresh values.
    init: str = ""
    init_strict: bool = True
    resume: str = ""

    # Optimisation: Adam as in the paper. The learning rate is lr * schedule(step), after a
    # linear warm-up over `warmup` steps; `step` multiplies by lr_gamma every lr_step steps,
    # `cosine` anneals to min_lr, `onecycle` rises from lr/25 (over warmup, or 30 % of the
    # steps when warmup is 0) and then anneals to min_lr.
    lr: float = 1e-3
    beta1: float = 0.9
    beta2: float = 0.999
    weight_decay: float = 0.0
    schedule: str = "constant"
    warmup: int = 0
    lr_step: int = 0
    lr_gamma: float = 0.5
    min_lr: float = 0.0
    grad_clip: float = 0.0
    batch_size: int = 4
    crop: tuple[int, int] = (96, 192)
    # Length: `steps` when > 0, else `epochs` passes over the training split.
    steps: int = 0
    epochs: int = 10

    # Loss (paper eq. total): coarse_weight * l(coarse) + refine_weight * l(refined); for a
    # sequence of iterative predictions (disp_sequence) RAFT-Stereo's sequence loss, whose
    # weights fall by sequence_gamma towards the first (dicc.train.loss).
    coarse_weight: float = 1.0
    refine_weight: float = 1.25
    smooth_l1_beta: float = 1.0
    sequence_gamma: float = 0.9

    # Augmentation of training samples (random crop always; the rest when `augment`), drawn
    # per view: brightness, contrast and gamma factors in [1 - s, 1 + s], noise sigma up to
    # `noise` (images in [0, 1]), vertical shift of the right view up to `vertical_jitter` px.
    augment: bool = True
    brightness: float = 0.2
    contrast: float = 0.2
    gamma: float = 0.2
    noise: float = 0.02
    vertical_jitter: float = 0.0

    # Evaluation, logging and checkpoints. eval_interval 0 evaluates at the end only;
    # eval_frames 0 uses the whole validation split; save_interval 0 saves at each evaluation.
    seed: int = 0
    eval_interval: int = 500
    eval_frames: int = 0
    best_metric: str = "epe"
    log_interval: int = 10
    save_interval: int = 0
    tensorboard: bool = True
    progress: bool = True
    profile: bool = False

    # This invocation only (not carried over by --resume): stop with a resumable checkpoint
    # after stop_after steps or time_limit minutes of wall clock, validations included (0: no
    # limit), to split a long run.
    stop_after: int = 0
    time_limit: float = 0.0

    # Machine. threads 0 leaves torch's thread count alone.
    num_workers: int = 0
    device: str = "auto"
    precision: str = "fp32"
    deterministic: bool = False
    threads: int = 0

    def validate(self) -> TrainConfig:
        """Raise UsageError for the first setting that cannot work; returns self."""
        positive = ("batch_size", "log_interval")
        non_negative = (
            "steps", "epochs", "warmup", "lr_step", "eval_interval", "eval_frames",
            "save_interval", "num_workers", "threads", "stop_after", "time_limit",
            "grad_clip", "weight_decay", "min_lr", "brightness", "contrast", "gamma", "noise",
            "vertical_jitter",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise UsageError(f"{name} must be positive, got {getattr(self, name)}")
        for name in non_negative:
            value = getattr(self, name)
            if value < 0 or not math.isfinite(value):
                raise UsageError(f"{name} must be >= 0, got {value}")
        if self.max_disp is not None and self.max_disp <= 0:
            raise UsageError(f"max_disp must be positive, got {self.max_disp}: leave it out to "
                             "take the training data's own range")
        if isinstance(self.seed, bool) or not 0 <= self.seed < MAX_SEED:
            # torch's generators take 64-bit seeds, and the data order adds the epoch to it.
            raise UsageError(f"seed must be an integer in [0, 2**62), got {self.seed}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise UsageError(f"lr must be a positive number, got {self.lr}")
        if not 0 < self.sequence_gamma <= 1:
            raise UsageError(f"sequence_gamma must be in (0, 1], got {self.sequence_gamma}: "
                             "0.9 is RAFT-Stereo's")
        if self.steps == 0 and self.epochs == 0:
            raise UsageError("the run has no length: set steps or epochs to a positive number")
        if len(self.crop) != 2 or min(self.crop) <= 0:
            raise UsageError(f"crop must be two positive sizes H W, got {list(self.crop)}")
        if self.schedule not in SCHEDULES:
            raise UsageError(f"unknown schedule {self.schedule!r}: choose from {SCHEDULES}")
        if self.schedule == "step" and self.lr_step == 0:
            raise UsageError("schedule 'step' needs lr_step > 0 (steps between lr drops)")
        check_precision(self.precision)
        if not (self.device in ("auto", "cpu") or self.device.startswith("cuda")):
            raise UsageError(f"unknown device {self.device!r}: use cpu, cuda, cuda:N or auto")
        if not self.data:
            raise UsageError("no training data: pass --data SPEC (e.g. rds.h5 or kitti2015:/path)")
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))


def _field_types() -> dict[str, Any]:
    return typing.get_type_hints(TrainConfig)


def _coerce(name: str, value: Any, kind: Any) -> Any:
    """`value` as the field's type, or UsageError naming the field and what it expects."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):  # an optional field: None means not set
        (inner,) = [t for t in typing.get_args(kind) if t is not type(None)]
        return None if value is None else _coerce(name, value, inner)
    if origin is dict:
        if not isinstance(value, dict):
            raise UsageError(f"{name} expects a table of options, got {value!r}")
        return dict(value)
    if origin is tuple:
        if not isinstance(value, list | tuple) or len(value) != len(typing.get_args(kind)):
            raise UsageError(f"{name} expects {len(typing.get_args(kind))} values, got {value!r}")
        return tuple(_coerce(name, v, t) for v, t in zip(value, typing.get_args(kind), strict=True))
    if kind is bool:
        if isinstance(value, str) and value.lower() in ("true", "false", "on", "off", "1", "0"):
            return value.lower() in ("true", "on", "1")
        if not isinstance(value, bool):
            raise UsageError(f"{name} expects true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not (
            isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        ):
            raise UsageError(f"{name} expects an integer, got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise UsageError(f"{name} expects a number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise UsageError(f"{name} expects text, got {value!r}")
        return value
    raise TypeError(f"TrainConfig field {name} has an unsupported type {kind}")


def apply(config: TrainConfig, values: dict[str, Any], source: str) -> TrainConfig:
    """A copy of `config` with `values` set; dotted keys ``table.key`` set one entry of a table."""
    kinds = _field_types()
    updates: dict[str, Any] = {}
    for key, value in values.items():
        name, _, sub = key.partition(".")
        if name not in kinds:
            close = difflib.get_close_matches(name, kinds, n=3)
            hint = f" (did you mean {' or '.join(close)}?)" if close else ""
            raise UsageError(f"{source}: unknown setting {name!r}{hint}")
        if sub:
            if typing.get_origin(kinds[name]) is not dict:
                raise UsageError(f"{source}: {name} is not a table, so {key!r} has no meaning")
            table = dict(updates.get(name, getattr(config, name)))
            table[sub] = value
            updates[name] = table
        else:
            updates[name] = _coerce(f"{source}: {name}", value, kinds[name])
    return dataclasses.replace(config, **updates)


def parse_value(text: str) -> Any:
    """A command-line value as TOML (``3e-4``, ``true``, ``[96, 192]``), else the text itself."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["lr=3e-4", "crop=[96,192]"]`` -> ``{"lr": 0.0003, "crop": [96, 192]}``."""
    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--set {pair!r}: expected KEY=VALUE, e.g. --set lr=3e-4")
        out[key.strip()] = parse_value(text.strip())
    return out


def read_file(path: str | Path) -> dict[str, Any]:
    """The settings in a TOML, YAML or JSON config file (a flat table, plus option tables)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json", ".yaml", ".yml"):
        raise UsageError(f"config file {path}: unknown format, use .toml, .yaml or .json")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        raise UsageError(f"cannot read config file {path}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"config file {path} is not text: pass a TOML, YAML or JSON file of "
                         "settings (data files go to --data)") from None
    try:
        if suffix == ".toml":
            values = tomllib.loads(text)
        elif suffix == ".json":
            values = json.loads(text)
        elif suffix in (".yaml", ".yml"):
            try:
                import yaml  # optional: only YAML configs need PyYAML
            except ImportError:
                raise UsageError(
                    f"{path}: YAML configs need PyYAML (pip install pyyaml), or use TOML"
                ) from None
            values = yaml.safe_load(text) or {}
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, ValueError) as err:
        if isinstance(err, UsageError):
            raise
        raise UsageError(f"config file {path} is not valid {suffix[1:]}: {err}") from None
    if not isinstance(values, dict):
        raise UsageError(f"config file {path} must hold a table of settings")
    return values


def load(path: str | Path, base: TrainConfig | None = None) -> TrainConfig:
    """A config file applied over `base` (default: the defaults)."""
    return apply(base or TrainConfig(), read_file(path), str(path))


SESSION_FIELDS = ("resume", "stop_after", "time_limit")
CONFIG_NAME = "config.toml"


def for_resume(folder: str | Path) -> TrainConfig:
    """The resolved config of the run in `folder`, set to continue it; the settings of one
    invocation only (:data:`SESSION_FIELDS`) are back at their defaults."""
    path = Path(folder) / CONFIG_NAME
    if not path.is_file():
        raise UsageError(
            f"--resume {folder}: no {CONFIG_NAME} there; pass a run folder of dicc train"
        )
    defaults = TrainConfig()
    reset = {name: getattr(defaults, name) for name in SESSION_FIELDS}
    return dataclasses.replace(load(path), **{**reset, "resume": str(folder), "out": str(folder)})


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def to_toml(config: TrainConfig) -> str:
    """The config as TOML text that :func:`load` reads back to an equal config."""
    values = config.to_dict()
    tables = {k: v for k, v in values.items() if isinstance(v, dict)}
    # TOML has no null: a field that is not set is left out, and reads back as None.
    lines = [f"{k} = {_toml_value(v)}" for k, v in values.items()
             if k not in tables and v is not None]
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"

