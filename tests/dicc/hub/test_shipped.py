"""The shipped names bound to their architecture and training data (dicc.hub.shipped)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from dicc.errors import UsageError
from dicc.evaluation.report.models import training_data
from dicc.hub import checkpoint
from dicc.hub.checkpoint import (
    available_pretrained,
    checkpoint_files,
    pretrained_path,
    read_sidecar,
)
from dicc.hub.resolve import resolve_model
from dicc.hub.shipped import BUDGETS, SHIPPED, ShippedModel, check_binding, shipped_model
from dicc.models.registry import architecture_of, list_models


def test_every_shipped_file_is_declared_and_every_declared_name_is_shipped():
    assert set(available_pretrained()) == set(SHIPPED)
    assert all(model.architecture in list_models() for model in SHIPPED.values())
    tags = [model.tag for model in SHIPPED.values()]
    assert len(set(tags)) == len(tags)  # a tag names one checkpoint


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_checkpoint_holds_its_declared_architecture_and_data(name):
    shipped = SHIPPED[name]
    sidecar = read_sidecar(pretrained_path(name))
    assert architecture_of(sidecar["model"], sidecar["options"]) == shipped.architecture
    loaded = resolve_model(shipped.tag)
    assert loaded.source == "pretrained" and training_data(loaded)[0] == shipped.trained_on


def test_the_architecture_of_a_checkpoint_is_the_most_specific_registry_name():
    assert architecture_of("dicc", {"matching_net": "unet"}) == "dicc-unet"
    assert architecture_of("dicc", {}) == "dicc-lite"  # the default Matching Net
    assert architecture_of("dicc", {"refine": "none"}) == "dicc-norefine"
    assert architecture_of("baseline3d", {"max_disp": 66}) == "baseline3d"
    assert shipped_model("dicc-unet.rds") is SHIPPED["dicc-rds"]
    assert shipped_model("dicc-unet") is None


def test_a_shipped_name_that_loads_another_network_is_refused(tmp_path, monkeypatch):
    weights, sidecar = checkpoint_files(pretrained_path("dicc-mix"))
    for source in (weights, sidecar):
        shutil.copy(source, tmp_path / source.name.replace("dicc-mix", "dicc-rds"))
    shutil.copy(weights, tmp_path / weights.name.replace("dicc-mix", "zoo-new"))
    shutil.copy(sidecar, tmp_path / sidecar.name.replace("dicc-mix", "zoo-new"))
    monkeypatch.setattr(checkpoint, "_weights_dir", lambda: tmp_path)
    with pytest.raises(UsageError, match="dicc-rds holds a dicc-lite network, but "
                       "dicc.hub.shipped declares it dicc-unet"):
        resolve_model("dicc-rds")
    with pytest.raises(UsageError, match="zoo-new is shipped but not declared"):
        resolve_model("zoo-new")
    with pytest.raises(UsageError, match="holds a dicc-lite"):
        check_binding("dicc-rds", json.loads(sidecar.read_text()))


def test_a_name_trained_at_a_shared_budget_says_it_in_its_tag_and_recipe(monkeypatch):
    from dicc.evaluation.report.models import default_specs

    # An architecture the zoo does not ship (its tag would name the shipped one otherwise).
    zoo = ShippedModel("zoo-new", "dicc-unet", "mix", "data/mix.h5", budget="zoo")
    monkeypatch.setitem(SHIPPED, zoo.name, zoo)
    assert zoo.tag == "dicc-unet.zoo_mix" and shipped_model("dicc-unet.zoo_mix") is zoo
    assert zoo.recipe == ("dicc train --config benchmarks/zoo/budget.toml --model dicc-unet "
                          "--data data/mix.h5 --out runs/zoo-new")
    assert (Path(__file__).parents[3] / BUDGETS["zoo"]).is_file()
    specs = default_specs()  # the zoo is many networks: named, not by default
    assert "zoo-new" not in specs and "dicc-mix" in specs
