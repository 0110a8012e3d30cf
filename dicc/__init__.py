"""dicc-stereo: DICC stereo network, baselines and the RDS robustness suite.

The public entry points are imported lazily, so that ``import dicc.datasets`` (or the
``rdsgen`` command) does not pay for building the model zoo:

- ``dicc.build_model(name, max_disp=..., **options)``: one registry over every model.
- ``dicc.load_checkpoint(path)``: rebuild a trained model from its safetensors + JSON sidecar.
- ``dicc.load_pretrained(name)``: a checkpoint shipped with the package, by name;
  ``dicc.load_pretrained(name, precision="bf16")`` (or ``"fp32"``) gives the inference model
  whose plain ``model(left, right)`` runs the fastest measured path (dicc.hub.engines), and
  ``dicc.compile_engine(model, engine, precision)`` runs a model by torch.compile, ONNX
  Runtime or OpenVINO.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "build_model": "dicc.models.registry",
    "list_models": "dicc.models.registry",
    "load_checkpoint": "dicc.hub.checkpoint",
    "load_pretrained": "dicc.hub.checkpoint",
    "compile_engine": "dicc.hub.engines",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dicc' has no attribute {name!r}")
