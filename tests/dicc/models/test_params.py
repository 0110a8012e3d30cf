"""Parameter counts, pinned, and within 10% of the paper where it gives them."""

import pytest

import dicc
from dicc.cli.info import PAPER_PARAMS
from dicc.models.layers import count_parameters

# model -> {part: parameters}; "total" is the whole model.
FEATURE, MATCHING = {"feature": 430_784}, {"matching": 1_125_185}
PINNED = {
    "dicc": {"total": 1_668_402, **FEATURE, **MATCHING, "refine": 112_433},
    "dicc-norefine": {"total": 1_555_969, **FEATURE, **MATCHING},
    "dicc-refine": {"total": 1_668_258, **FEATURE, **MATCHING, "refine": 112_289},
    "dicc-warp": {"total": 1_668_690, **FEATURE, **MATCHING, "refine": 112_721},
    "dicc-lite": {"total": 1_407_330, **FEATURE, "matching": 864_113, "refine": 112_433},
    "baseline3d": {"total": 4_216_065, **FEATURE, "matching": 3_785_281},
    "ssd": {"total": 0},
    "sgbm": {"total": 0},
    "regression": {"total": 1_657_810, "stem": 1_792, "unet": 1_655_585, "coarse_head": 433},
}


def _counts(model):
    return {"total": count_parameters(model)} | {
        name: count_parameters(child) for name, child in model.named_children()
    }


@pytest.mark.parametrize("name", dicc.list_models())
def test_parameter_counts_are_pinned(name):
    assert _counts(dicc.build_model(name)) == PINNED[name]


def test_counts_do_not_depend_on_max_disp():
    assert _counts(dicc.build_model("dicc", max_disp=48)) == PINNED["dicc"]
    assert _counts(dicc.build_model("baseline3d", max_disp=432)) == PINNED["baseline3d"]


@pytest.mark.parametrize(("model", "part"), sorted(PAPER_PARAMS))
def test_counts_within_ten_percent_of_the_paper(model, part):
    assert abs(PINNED[model][part] / PAPER_PARAMS[(model, part)] - 1) < 0.10


def test_ssd_on_features_trains_a_feature_net():
    model = dicc.build_model("ssd", source="features")
    assert count_parameters(model) == PINNED["dicc"]["feature"]
