"""Parameter counts, pinned, and within 10% of the paper where it gives them."""

import pytest

import dicc
from dicc.cli.info import PAPER_PARAMS
from dicc.models.layers import count_parameters

# model -> {part: parameters}; "total" is the whole model.
FEATURE, UNET, LITE = {"feature": 430_784}, {"matching": 1_125_185}, {"matching": 864_113}
PINNED = {
    "dicc": {"total": 1_407_330, **FEATURE, **LITE, "refine": 112_433},
    "dicc-norefine": {"total": 1_294_897, **FEATURE, **LITE},
    "dicc-refine": {"total": 1_407_186, **FEATURE, **LITE, "refine": 112_289},
    "dicc-warp": {"total": 1_407_618, **FEATURE, **LITE, "refine": 112_721},
    "dicc-unet": {"total": 1_668_402, **FEATURE, **UNET, "refine": 112_433},
    "dicc-lite": {"total": 1_407_330, **FEATURE, **LITE, "refine": 112_433},
    "baseline3d": {"total": 4_216_065, **FEATURE, "matching": 3_785_281},
    "ssd": {"total": 0},
    "sgbm": {"total": 0},
    "regression": {"total": 1_657_810, "stem": 1_792, "unet": 1_655_585, "coarse_head": 433},
}
# Sized by the paper's GFLOPs per disparity level (docs/models.md), not by its parameters.
SIZED_BY_COST = {"dicc", "dicc-lite"}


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
def test_counts_within_ten_percent_of_the_paper_except_the_lite_net(model, part):
    deviation = PINNED[model][part] / PAPER_PARAMS[(model, part)] - 1
    if model in SIZED_BY_COST:
        assert deviation < -0.10  # 17.2 % (whole model) and 25.5 % (Matching Net) fewer
    else:
        assert abs(deviation) < 0.10


def test_ssd_on_features_trains_a_feature_net():
    model = dicc.build_model("ssd", source="features")
    assert count_parameters(model) == PINNED["dicc"]["feature"]
