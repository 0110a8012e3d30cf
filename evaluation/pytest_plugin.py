"""pytest plugin installed with dicc-stereo: lets any stereo network face the property suites.

``pytest -m invariance --stereo-model package.module:factory`` runs the suites on the model
that ``factory()`` returns instead of the project's own models.
"""

from __future__ import annotations

import importlib

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--stereo-model",
        action="append",
        default=[],
        metavar="MODULE:FACTORY",
        help="a callable returning a stereo model to certify (repeatable); "
        "default: the project's own models",
    )


def load_factory(spec: str):
    """Resolve ``package.module:factory`` to the callable; a bad spec is a usage error."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise pytest.UsageError(f"--stereo-model {spec!r}: expected MODULE:FACTORY")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        message = f"--stereo-model {spec!r}: cannot import {module_name}: {err}"
        raise pytest.UsageError(message) from err
    try:
        return getattr(module, attr)
    except AttributeError:
        raise pytest.UsageError(f"--stereo-model {spec!r}: {module_name} has no {attr}") from None
