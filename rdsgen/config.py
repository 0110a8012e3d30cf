"""Every generation option of rdsgen in one typed dataclass: CLI -> RDSParams -> generator.

Field names are the CLI option names with underscores (``--max-disp`` -> ``max_disp``); the
same names key the ``params`` JSON stored in each HDF5 file, so a file says exactly how to
regenerate any of its frames.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from rdsgen.errors import UsageError

TEXTURES = ("dots", "photo")
_TYPES = {"int": int, "float": float, "str": str}  # field annotations are strings here


def _opt(default: Any, help: str, **extra: Any) -> Any:
    return field(default=default, metadata={"help": help, **extra})


@dataclass(frozen=True)
class RDSParams:
    """Parameters of one RDS data set. Lengths and disparities are pixels at full resolution."""

    n: int = _opt(2000, "number of frames, train + test")
    test_fraction: float = _opt(0.1, "fraction of the frames put in the `test` group")
    height: int = _opt(256, "frame height")
    width: int = _opt(512, "frame width")
    max_disp: float = _opt(64.0, "largest disparity (nearest surface)")
    # A small positive floor keeps every pixel displaced, so no frame has a region that needs
    # no matching at all, while leaving almost the whole [0, max_disp) range in use.
    min_disp: float = _opt(4.0, "smallest disparity (farthest surface)")
    seed: int = _opt(0, "data set seed; frame i depends only on (seed, i, parameters)")
    dot_size: int = _opt(3, "dot side (3-px dots train fast on a CPU; 1-px dots much slower)")
    dot_density: float = _opt(0.5, "fraction of dot cells that carry a dot, in (0, 1]")
    dot_levels: int = _opt(2, "intensity levels: 2 = binary dots, more = grey dots")
    noise: float = _opt(0.0, "per-view Gaussian noise sigma, grey levels of 255")
    contrast: float = _opt(1.0, "right/left contrast ratio")
    correlation: float = _opt(
        1.0, "texture correlation of the right view: 1 correlated, -1 anti-correlated"
    )
    texture: str = _opt("dots", "surface texture", choices=TEXTURES)
    supersample: int = _opt(4, "horizontal supersampling of the renderer (>= 4)")
    min_objects: int = _opt(1, "fewest foreground objects per frame")
    max_objects: int = _opt(5, "most foreground objects per frame")
    max_slope: float = _opt(0.5, "largest disparity gradient of a surface, pixels per pixel")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            expected = _TYPES[f.type]
            if expected is float and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, f.name, float(value))
            elif not isinstance(value, expected) or isinstance(value, bool):
                raise UsageError(
                    f"{_flag(f.name)} must be {expected.__name__}, got {value!r}; "
                    f"pass a {expected.__name__} value"
                )
        _validate(self)

    @property
    def n_test(self) -> int:
        """Frames in the `test` group (the last ones by frame index)."""
        return int(round(self.n * self.test_fraction))

    @property
    def n_train(self) -> int:
        """Frames in the `train` group (frame indices 0 .. n_train-1)."""
        return self.n - self.n_test

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RDSParams:
        """Strict inverse of :meth:`to_dict`: unknown or missing keys are errors, because a
        silently defaulted parameter would regenerate different frames."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        missing = sorted(names - set(data))
        if unknown:
            raise UsageError(
                f"unknown rdsgen parameter(s) {', '.join(unknown)}; "
                "the file was written by another rdsgen version, use that version"
            )
        if missing:
            raise UsageError(
                f"rdsgen parameter(s) {', '.join(missing)} missing; "
                "the file was written by another rdsgen version, use that version"
            )
        return cls(**data)

    @classmethod
    def from_json(cls, text: str) -> RDSParams:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise UsageError(f"params are not valid JSON ({err}); regenerate the file") from err
        if not isinstance(data, dict):
            raise UsageError("params JSON is not an object; regenerate the file")
        return cls.from_dict(data)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise UsageError(message)


def _validate(p: RDSParams) -> None:
    for name in ("test_fraction", "max_disp", "min_disp", "dot_density", "noise", "contrast",
                 "correlation", "max_slope"):
        _check(math.isfinite(getattr(p, name)), f"{_flag(name)} must be a finite number")
    _check(0 < p.n < 2**63, f"--n {p.n} must be a frame count in [1, 2**63)")
    _check(0 <= p.seed < 2**63, f"--seed {p.seed} must be in [0, 2**63)")
    _check(0.0 <= p.test_fraction < 1.0, f"--test-fraction {p.test_fraction} must be in [0, 1)")
    _check(p.height >= 16 and p.width >= 16,
           f"frames of {p.height}x{p.width} are too small; use --height and --width >= 16")
    _check(p.max_disp > 0, f"--max-disp {p.max_disp} must be positive")
    _check(p.max_disp < p.width,
           f"--max-disp {p.max_disp:g} must be smaller than --width {p.width}; "
           "lower --max-disp or widen the frames")
    _check(p.min_disp >= 0, f"--min-disp {p.min_disp:g} must be >= 0")
    _check(p.min_disp <= p.max_disp,
           f"--min-disp {p.min_disp:g} is larger than --max-disp {p.max_disp:g}; "
           "swap them or change one")
    _check(1 <= p.dot_size <= min(p.height, p.width) // 4,
           f"--dot-size {p.dot_size} must be in [1, {min(p.height, p.width) // 4}] "
           "(a quarter of the smaller frame side)")
    _check(0.0 < p.dot_density <= 1.0,
           f"--dot-density {p.dot_density:g} must be in (0, 1]; 0.5 is classic")
    _check(2 <= p.dot_levels <= 256,
           f"--dot-levels {p.dot_levels} must be in [2, 256]; 2 = binary dots")
    _check(p.noise >= 0, f"--noise {p.noise:g} must be >= 0 (a Gaussian sigma)")
    _check(p.contrast > 0, f"--contrast {p.contrast:g} must be positive (right/left ratio)")
    _check(-1.0 <= p.correlation <= 1.0, f"--correlation {p.correlation:g} must be in [-1, 1]")
    _check(p.texture in TEXTURES,
           f"--texture {p.texture!r} is not one of {', '.join(TEXTURES)}")
    _check(4 <= p.supersample <= 16, f"--supersample {p.supersample} must be in [4, 16]")
    _check(0 <= p.min_objects <= p.max_objects <= 32,
           f"--min-objects {p.min_objects} and --max-objects {p.max_objects} must satisfy "
           "0 <= min <= max <= 32")
    # Above 1 px/px a surface would fold over itself in one of the views (the renderer inverts
    # x -> x +- d(x)/2, which must stay monotonic).
    _check(0.0 <= p.max_slope <= 1.0, f"--max-slope {p.max_slope:g} must be in [0, 1]")
