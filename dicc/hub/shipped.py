"""The shipped names, each bound to the architecture it loads and the data it learned from.

Every name of :data:`SHIPPED` is a checkpoint in ``dicc/weights`` (or a planned one, which its
``recipe`` makes). Its ``tag`` ``ARCHITECTURE.DOMAIN`` (timm's ``model.tag``: ``dicc-unet.rds``)
says both at a glance and loads wherever the name does. The binding is checked when a shipped
checkpoint loads (:func:`check_binding`): a name never loads another network than the one
declared here, and a shipped file that is not declared here is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dicc.errors import UsageError
from dicc.models.registry import architecture_of, list_models


@dataclass(frozen=True)
class ShippedModel:
    """A shipped name: ``architecture`` (a registry name), the domain of the labelled data it
    was ``trained_on`` (the report's training-domain keys: ``rds``, ``rds-random``, ``photo``,
    ``photo2``, ``mix`` or a dataset's name), the ``data`` its recipe trains on, the
    checkpoint it starts from (``init``, "" for none) and the ``budget`` it was trained at
    (a key of :data:`BUDGETS`, "" for dicc train's defaults): the zoo's networks share one,
    and its name heads the tag's recipe part (``psmnet.zoo_mix``), as timm's tags do."""

    name: str
    architecture: str
    trained_on: str
    data: str
    init: str = ""
    budget: str = ""

    @property
    def tag(self) -> str:
        recipe = f"{self.budget}_{self.trained_on}" if self.budget else self.trained_on
        return f"{self.architecture}.{recipe}"

    @property
    def recipe(self) -> str:
        """The ``dicc train`` command that makes it (the data file made by ``rdsgen``)."""
        config = f"--config {BUDGETS[self.budget]} " if self.budget else ""
        init = f" --init {self.init}" if self.init else ""
        return (f"dicc train {config}--model {self.architecture} --data {self.data}{init} "
                f"--out runs/{self.name}")


# Training budgets shared by several shipped names: their config files (in a checkout).
BUDGETS = {"zoo": "benchmarks/zoo/budget.toml"}


SHIPPED: dict[str, ShippedModel] = {model.name: model for model in (
    ShippedModel("dicc-rds", "dicc-unet", "rds", "rds.h5"),
    ShippedModel("baseline3d-rds", "baseline3d", "rds", "rds.h5"),
    ShippedModel("regression-rds", "regression", "rds", "rds.h5"),
    ShippedModel("dicc-photo", "dicc-unet", "photo", "photo.h5"),
    ShippedModel("regression-photo", "regression", "photo", "photo.h5"),
    ShippedModel("baseline3d-photo", "baseline3d", "photo", "photo.h5"),
    ShippedModel("dicc-mix", "dicc-lite", "mix", "mix.h5"),
    ShippedModel("dicc-rds-random", "dicc-lite", "rds-random", "rds-random.h5"),
    ShippedModel("dicc-photo2", "dicc-lite", "photo2", "photo2.h5"),
    # The zoo (docs/results.md, "The zoo verdict"): the field's designs at one budget.
    *(ShippedModel(f"zoo-{architecture}", architecture, "mix", "data/mix.h5", budget="zoo")
      for architecture in ("dispnetc", "regression", "raft-stereo", "stereonet", "gwcnet",
                           "psmnet", "baseline3d")),
    # budget.toml's --model dicc builds the lite Matching Net, the registry's dicc-lite.
    ShippedModel("zoo-dicc", "dicc-lite", "mix", "data/mix.h5", budget="zoo"),
)}


def shipped_model(spec: str) -> ShippedModel | None:
    """The shipped model that ``spec`` names, by its name or its tag (None: not one)."""
    if spec in SHIPPED:
        return SHIPPED[spec]
    return next((model for model in SHIPPED.values() if model.tag == spec), None)


def check_binding(name: str, sidecar: dict[str, Any]) -> ShippedModel:
    """The declaration of shipped checkpoint ``name``, its sidecar (model and options, as
    :func:`dicc.hub.checkpoint.read_sidecar` reads them) checked to build the declared
    architecture; UsageError for an undeclared name or another network."""
    shipped = SHIPPED.get(name)
    if shipped is None:
        raise UsageError(f"dicc/weights/{name} is shipped but not declared in "
                         "dicc.hub.shipped.SHIPPED: declare its architecture and data there")
    built = architecture_of(str(sidecar.get("model")), sidecar.get("options") or {})
    if built != shipped.architecture:
        raise UsageError(f"shipped checkpoint {name} holds a {built} network, but dicc.hub."
                         f"shipped declares it {shipped.architecture}: correct one of them")
    return shipped


def architecture_text(spec: str, checkpoint: dict[str, Any] | None,
                      source: str) -> tuple[str, str]:
    """(registry name, its text) of the network that ``spec`` loads, given its checkpoint's
    sidecar and its source (:class:`dicc.hub.resolve.LoadedModel`'s): a shipped name's
    declared architecture with its tag, a checkpoint's most specific registry name, a
    registry name itself; ``user network`` for the rest (no paper count belongs to it)."""
    shipped = shipped_model(spec)
    if shipped is not None:
        return shipped.architecture, f"{shipped.architecture} ({shipped.tag})"
    if isinstance(checkpoint, dict) and checkpoint.get("model") in list_models():
        architecture = architecture_of(checkpoint["model"], checkpoint.get("options") or {})
        return architecture, architecture
    return (spec, spec) if source == "registry" else ("user network", "user network")
