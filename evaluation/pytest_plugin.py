"""pytest plugin installed with dicc-stereo: lets any stereo network face the property suites.

``pytest -m invariance --stereo-model package.module:factory`` runs the suites on the model
that ``factory()`` returns instead of the project's own models. A user runs the installed
suite with

    pytest --pyargs dicc.evaluation.invariance_suite -m invariance --stereo-model pkg.mod:make

Tests ask for the ``stereo_case`` fixture (a :class:`StereoCase`, one per model, session
scoped) or ``stereo_model`` (just the model, in eval mode). Without ``--stereo-model`` they run
on the project's models, where Baseline3D is a negative control: it is known to violate the
displacement-invariance properties, and the suite asserts that it does. A user's model is
always expected to satisfy every property. torch and dicc are imported only when a model is
built, so this plugin costs nothing in unrelated test runs.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import pytest

# Project models the suite runs by default: id -> (registry name, options, properties the model
# is known to violate). Property names are those of dicc.evaluation.invariance_suite.
PROJECT_MODELS: dict[str, tuple[str, dict[str, Any], frozenset[str]]] = {
    "dicc": ("dicc", {}, frozenset()),
    "ssd-pixels": ("ssd", {"source": "pixels"}, frozenset()),
    "ssd-features": ("ssd", {"source": "features"}, frozenset()),
    "baseline3d": ("baseline3d", {}, frozenset({"permutation", "locality"})),
}


@dataclass(frozen=True)
class StereoCase:
    """A model under test and the properties it is known to violate (negative controls)."""

    id: str
    model: Any
    violates: frozenset[str] = frozenset()

    def expects(self, prop: str) -> bool:
        """True when the model must satisfy property ``prop``, False when it must violate it."""
        return prop not in self.violates


def pytest_configure(config: pytest.Config) -> None:
    # Registered here too, so that --strict-markers works in a user's project.
    config.addinivalue_line(
        "markers", "invariance: displacement-invariance property tests (--stereo-model)"
    )
    config.addinivalue_line("markers", "matching: fast tests that a model really matches pixels")
    for spec in config.getoption("stereo_model"):
        load_factory(spec)  # a bad spec stops the run before collection, with one line


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "stereo_case" in metafunc.fixturenames:
        specs = metafunc.config.getoption("stereo_model") or list(PROJECT_MODELS)
        metafunc.parametrize("stereo_case", specs, indirect=True, scope="session")


@pytest.fixture(scope="session")
def stereo_case(request: pytest.FixtureRequest) -> StereoCase:
    """The model of this parametrisation, built once per session and put in eval mode."""
    key = request.param
    if key in PROJECT_MODELS:
        # Imported here, not at the top: pytest loads this plugin in every session of every
        # project that installs dicc-stereo, and only a run that uses it should pay for torch.
        import torch  # (see above)

        from dicc.models.registry import build_model  # (see above)

        name, options, violates = PROJECT_MODELS[key]
        torch.manual_seed(0)
        return StereoCase(key, build_model(name, **options).eval(), violates)
    model = load_factory(key)()
    if not callable(getattr(model, "eval", None)):
        raise pytest.UsageError(
            f"--stereo-model {key!r} returned {type(model).__name__}, not a torch.nn.Module"
        )
    model.eval()
    return StereoCase(key, model)


@pytest.fixture(scope="session")
def stereo_model(stereo_case: StereoCase) -> Any:
    """The model under test, in eval mode."""
    return stereo_case.model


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
