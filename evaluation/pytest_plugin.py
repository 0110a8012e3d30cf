"""pytest plugin installed with dicc-stereo: lets any stereo network face the property suites.

``--stereo-model SPEC`` (repeatable) runs the suites on the network that SPEC names instead of
the project's own models. SPEC is anything ``dicc eval --model`` takes
(:func:`dicc.hub.resolve.resolve_model`): a shipped name (``dicc-rds``), a registry name
(``sgbm``; networks with weights are built untrained), a checkpoint or run folder,
``package.module:factory[?k=v&...]``, a TorchScript file or an ``.onnx`` file. A user runs

    pytest --pyargs dicc.evaluation.invariance_suite dicc.evaluation.matching_suite \
        -m "invariance or matching" --stereo-model pkg.mod:make

The invariance suite asks for the ``stereo_case`` fixture, the matching suite for
``matching_case`` (each a :class:`StereoCase`, one per model, session scoped). Without
``--stereo-model`` each runs on its own project models, among them negative controls
(:data:`PROJECT_MODELS`, :data:`MATCHING_MODELS`) that are known to violate some properties:
the suites assert that they do. A user's model is expected to satisfy every property.

A test that does not apply to a model (the invariance suite on a network without
``features`` / ``matching_cost``) is skipped with the reason; a ``--stereo-model`` that no test
applies to is an error, never a pass. ``--invariance-examples``, ``--invariance-seed`` and
``--invariance-height`` set how many examples each invariance property draws, from which seed,
on images how many rows high.

torch and dicc are imported only when a model is built, so this plugin costs nothing in
unrelated test runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pytest

# Project models the invariance suite runs by default: id -> (registry name, options,
# properties the model is known to violate). Property names are those of
# dicc.evaluation.invariance_suite. Baseline3D's 3D convolutions couple the shifts of its
# matching_cost (permutation, locality); it keeps forward_cost, because its 3D net lives
# inside matching_cost instead of behind it: forward's cost is matching_cost over shifts
# 0..D'-1 (measured at 48 x 96 px: max difference 8e-9 against a tolerance of 3e-6).
PROJECT_MODELS: dict[str, tuple[str, dict[str, Any], frozenset[str]]] = {
    "dicc": ("dicc", {}, frozenset()),  # the lite Matching Net, the default
    "dicc-unet": ("dicc-unet", {}, frozenset()),  # the shipped DICC checkpoints' net
    "ssd-pixels": ("ssd", {"source": "pixels"}, frozenset()),
    "ssd-features": ("ssd", {"source": "features"}, frozenset()),
    "baseline3d": ("baseline3d", {}, frozenset({"permutation", "locality"})),
}

# Models the matching suite runs by default: id -> (--stereo-model spec, properties known to
# be violated). Property names are those of dicc.evaluation.matching_suite. The left-only net
# cannot know a disparity and ignores the right view; regression-photo, trained on photo
# textures, guesses from context and collapses on random dots (it still depends on its right
# view: it changes by ~4 px when that view is replaced).
MATCHING_MODELS: dict[str, tuple[str, frozenset[str]]] = {
    "dicc-rds": ("dicc-rds", frozenset()),
    "sgbm": ("sgbm", frozenset()),
    "left-only": ("dicc.evaluation.matching_suite:make_left_only",
                  frozenset({"accuracy", "binocular"})),
    "regression-photo": ("regression-photo", frozenset({"accuracy"})),
}

# Disparity range (pixels) of a model the suites build from scratch (registry names, and the
# adapter's default for a network that declares none): the suites' frames stay below 32 px.
SUITE_MAX_DISP = 48


@dataclass(frozen=True)
class StereoCase:
    """A model under test and the properties it is known to violate (negative controls).

    ``network``: the network itself, which the invariance suite probes (``features``,
    ``matching_cost``, ``matching_mode``); ``model``: the same behind the one interface,
    :class:`dicc.hub.adapter.StereoAdapter`, ``model(left, right) -> dict`` with ``disp``.
    """

    id: str
    network: Any
    model: Any
    violates: frozenset[str] = frozenset()

    def __repr__(self) -> str:
        # Short: a failing example names the model, it does not print its module tree.
        return f"StereoCase({self.id})"

    def expects(self, prop: str) -> bool:
        """True when the model must satisfy property ``prop``, False when it must violate it."""
        return prop not in self.violates


@dataclass(frozen=True)
class InvarianceOptions:
    """How the invariance suite explores: ``examples`` per property, hypothesis ``seed``
    (None: derandomized, the same examples every run), images ``height`` rows high."""

    examples: int = 6
    seed: int | None = None
    height: int = 48


_LOADED = pytest.StashKey[dict[str, Any]]()  # --stereo-model spec -> its LoadedModel
_CASES = pytest.StashKey[dict[str, StereoCase]]()  # model id -> its case, built once
_CASE_FIXTURES = ("stereo_case", "matching_case")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("dicc-stereo", "stereo network property suites")
    group.addoption(
        "--stereo-model",
        action="append",
        default=[],
        metavar="SPEC",
        help="a stereo network to certify (repeatable): shipped or registry name, checkpoint, "
        "package.module:factory[?k=v], TorchScript or .onnx file; default: the project's models",
    )
    group.addoption("--invariance-examples", type=int, default=6, metavar="N",
                    help="examples each invariance property draws (default 6)")
    group.addoption("--invariance-seed", type=int, default=None, metavar="S",
                    help="hypothesis seed of the invariance suite (default: derandomized)")
    group.addoption("--invariance-height", type=int, default=48, metavar="H",
                    help="rows of the invariance suite's images (default 48)")


def pytest_configure(config: pytest.Config) -> None:
    # Registered here too, so that --strict-markers works in a user's project.
    config.addinivalue_line(
        "markers", "invariance: displacement-invariance property tests (--stereo-model)"
    )
    config.addinivalue_line("markers", "matching: fast tests that a model really matches pixels")
    options = invariance_options(config)
    if options.examples < 1 or options.height < 1:
        raise pytest.UsageError(
            f"--invariance-examples and --invariance-height must be positive, got "
            f"{options.examples} and {options.height}"
        )
    config.stash[_CASES] = {}
    specs = list(dict.fromkeys(config.getoption("stereo_model")))
    # Every spec is resolved now: a bad one stops the run before collection, with one line.
    config.stash[_LOADED] = {spec: _resolve(spec) for spec in specs}
    if specs:
        config.pluginmanager.register(ApplicabilityCheck(specs), "dicc-stereo-applicability")


def invariance_options(config: pytest.Config) -> InvarianceOptions:
    """The session's ``--invariance-*`` options."""
    return InvarianceOptions(
        examples=config.getoption("invariance_examples"),
        seed=config.getoption("invariance_seed"),
        height=config.getoption("invariance_height"),
    )


def _resolve(spec: str) -> Any:
    """The LoadedModel of ``spec`` (dicc.hub.resolve), on the CPU; a bad spec is a usage error."""
    # Imported here, not at the top: pytest loads this plugin in every session of every
    # project that installs dicc-stereo, and only a run that uses it should pay for torch.
    from dicc.errors import UsageError  # (see above)
    from dicc.hub.resolve import resolve_model  # (see above)

    try:
        # Untrained networks are allowed: the invariance properties are the architecture's,
        # and the matching suite fails an untrained matcher on its own.
        return resolve_model(spec, device="cpu", allow_untrained=True,
                             default_max_disp=SUITE_MAX_DISP)
    except UsageError as err:
        # resolve_model names the option it serves (--model); here it is --stereo-model.
        message = str(err)
        message = (message.replace("--model", "--stereo-model", 1)
                   if message.startswith("--model") else f"--stereo-model {spec}: {message}")
        raise pytest.UsageError(message) from None


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    specs = list(metafunc.config.stash[_LOADED])
    defaults = {"stereo_case": PROJECT_MODELS, "matching_case": MATCHING_MODELS}
    for name, models in defaults.items():
        if name in metafunc.fixturenames:
            metafunc.parametrize(name, specs or list(models), indirect=True, scope="session")


def _case(config: pytest.Config, key: str) -> StereoCase:
    """The case of model ``key`` (a --stereo-model spec or a default model id), built once."""
    cases = config.stash[_CASES]
    if key not in cases:
        # Imported here for the reason given in _resolve: only a run that builds a model
        # pays for torch.
        import torch  # (see above)

        from dicc.hub.adapter import StereoAdapter  # (see above)
        from dicc.models.registry import build_model  # (see above)

        violates: frozenset[str] = frozenset()
        if key in config.stash[_LOADED]:
            model = config.stash[_LOADED][key].model
        elif key in PROJECT_MODELS:
            name, options, violates = PROJECT_MODELS[key]
            torch.manual_seed(0)
            model = build_model(name, **options).eval()
        else:
            spec, violates = MATCHING_MODELS[key]
            model = _resolve(spec).model
        adapter = model if isinstance(model, StereoAdapter) else StereoAdapter(model, key)
        cases[key] = StereoCase(key, adapter.net, adapter.eval(), violates)
    return cases[key]


@pytest.fixture(scope="session")
def stereo_case(request: pytest.FixtureRequest) -> StereoCase:
    """The invariance suite's model of this parametrisation, in eval mode."""
    return _case(request.config, request.param)


@pytest.fixture(scope="session")
def matching_case(request: pytest.FixtureRequest) -> StereoCase:
    """The matching suite's model of this parametrisation, in eval mode."""
    return _case(request.config, request.param)


@pytest.fixture(scope="session")
def stereo_model(stereo_case: StereoCase) -> Any:
    """The invariance suite's network under test, in eval mode."""
    return stereo_case.network


@pytest.fixture(scope="session")
def invariance(request: pytest.FixtureRequest) -> InvarianceOptions:
    """The session's ``--invariance-*`` options."""
    return invariance_options(request.config)


class ApplicabilityCheck:
    """Fails a run in which no test applied to some ``--stereo-model``: every test on it was
    skipped (or none was selected), so nothing was certified. Registered by pytest_configure
    when ``--stereo-model`` is given."""

    def __init__(self, specs: list[str]) -> None:
        self.specs = specs
        self.model_of: dict[str, str] = {}  # test node id -> the model it runs on
        self.outcomes: dict[str, list[tuple[str, str]]] = {}  # model -> (outcome, skip reason)
        self.problems: list[str] = []

    def pytest_collection_modifyitems(self, items: list[pytest.Item]) -> None:
        for item in items:
            params = getattr(getattr(item, "callspec", None), "params", {})
            for name in _CASE_FIXTURES:
                if name in params:
                    self.model_of[item.nodeid] = params[name]

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        model = self.model_of.get(report.nodeid)
        if model is None:
            return
        if report.skipped:
            longrepr = report.longrepr
            reason = longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)
            self.outcomes.setdefault(model, []).append(
                ("skipped", reason.removeprefix("Skipped: ")))
        elif report.when == "call" or report.failed:
            self.outcomes.setdefault(model, []).append((report.outcome, ""))

    def pytest_sessionfinish(self, session: pytest.Session, exitstatus: int) -> None:
        for spec in self.specs:
            outcomes = self.outcomes.get(spec, [])
            if any(outcome != "skipped" for outcome, _ in outcomes):
                continue
            reasons = "; ".join(dict.fromkeys(why for _, why in outcomes)) or (
                "no test of the suites was selected: run pytest --pyargs "
                "dicc.evaluation.invariance_suite dicc.evaluation.matching_suite "
                "-m 'invariance or matching'")
            self.problems.append(f"no invariance or matching test applies to {spec}: {reasons}")
        if self.problems and exitstatus in (pytest.ExitCode.OK,
                                            pytest.ExitCode.NO_TESTS_COLLECTED):
            session.exitstatus = pytest.ExitCode.TESTS_FAILED

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        for line in self.problems:
            terminalreporter.write_line(f"ERROR: {line}", red=True, bold=True)
