"""What the report says a model was trained on, read from its checkpoint's sidecar."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from dicc.evaluation.report.models import (
    Entry,
    adaptation_data,
    is_users,
    learning_curve,
    parse_trained_on,
    saw_dots,
    training_budget,
    training_data,
    weights_text,
)
from dicc.evaluation.report.sections import (
    _seen_mark,
    _training_mismatch,
    trained_text,
    zero_shot_entries,
)

PHOTO = {"spec": "photo.h5", "name": "rds", "params": {"texture": "photo", "dot_size": 3}}
DOTS = {"spec": "rds.h5", "name": "rds", "params": {"texture": "dots", "dot_size": 3}}
MOTORCYCLE = {"spec": "motorcycle", "name": "motorcycle", "split": "test"}


def _loaded(sidecar: dict | None, source: str = "checkpoint") -> SimpleNamespace:
    """What the report reads of a loaded model: its source, sidecar and range."""
    return SimpleNamespace(source=source, checkpoint=sidecar, max_disp=66)


def _entry(sidecar: dict | None) -> Entry:
    loaded = _loaded(sidecar)
    trained_on, params = training_data(loaded)
    return Entry("x", loaded, trained_on=trained_on, train_params=params,
                 adapted_on=adaptation_data(loaded))


def test_a_trained_checkpoint_is_trained_on_its_own_data():
    entry = _entry({"dataset": DOTS})
    assert (entry.trained_on, entry.train_params, entry.adapted_on) == ("rds", DOTS["params"], "")
    assert trained_text(entry) == "RDS (random dots)"
    assert _seen_mark(entry, "rds") == " (own)" and _seen_mark(entry, "photo") == ""


def test_an_adapted_checkpoint_is_trained_on_its_bases_data_and_adapted_on_its_own():
    # dicc-photo adapted on Motorcycle: photo-trained, not "trained on motorcycle".
    entry = _entry({"dataset": MOTORCYCLE, "adaptation": {"from": {"dataset": PHOTO}}})
    assert (entry.trained_on, entry.adapted_on) == ("photo", "motorcycle")
    assert trained_text(entry) == "photo texture, adapted on motorcycle (no labels)"
    assert _seen_mark(entry, "motorcycle") == " (adapted)"
    assert _seen_mark(entry, "photo") == " (own)" and _seen_mark(entry, "rds") == ""
    # Adapted on random dots: RDS is where it adapted, not its training domain.
    dots = _entry({"dataset": DOTS, "adaptation": {"from": {"dataset": PHOTO}}})
    assert dots.train_params == PHOTO["params"] and _seen_mark(dots, "rds") == " (adapted)"
    assert trained_text(dots) == "photo texture, adapted on RDS (random dots) (no labels)"


def test_an_adaptation_that_did_not_record_its_base_says_unknown():
    entry = _entry({"dataset": DOTS, "adaptation": {"from": {"spec": "old"}}})
    assert (entry.trained_on, entry.train_params, entry.adapted_on) == ("unknown", None, "rds")


def test_no_checkpoint_and_user_networks():
    assert training_data(_loaded(None)) == ("nothing", None)
    assert adaptation_data(_loaded(None)) == ""
    assert training_data(_loaded({"dataset": DOTS}, source="factory")) == ("unknown", None)


def test_the_training_budget_comes_from_the_sidecar():
    trained = {"step": 2000, "total_steps": 4000, "train_minutes": 16.04,
               "config": {"precision": "bf16"}}
    assert training_budget(_loaded(trained)) == "4000 steps, weights of step 2000, 16.0 min, bf16"
    # A 0.1 sidecar without the fields says what it lacks instead of guessing.
    assert training_budget(_loaded({"step": 1200})) == "1200 steps, minutes not recorded"
    adapted = {"step": 150, "total_steps": 150, "train_minutes": 11.11,
               "config": {"precision": "fp32"}, "adaptation": {"steps": 150}}
    assert training_budget(_loaded(adapted)) == "adapted without labels: 150 steps, 11.1 min"
    assert training_budget(_loaded(None)) == "none"
    assert training_budget(_loaded(trained, source="factory")) == "unknown"


def test_a_fine_tune_counts_the_training_of_its_base():
    tuned = {"step": 3000, "total_steps": 3000, "train_minutes": 80.0,
             "config": {"precision": "fp32"},
             "init_from": {"spec": "runs/a/last", "total_steps": 3000, "train_minutes": 82.18}}
    assert training_budget(_loaded(tuned)) == (
        "3000 steps, 80.0 min, fp32, from runs/a/last (3000 steps, 82.2 min)")
    tuned["init_from"] = {"spec": "x"}  # a base that could not be read when the run began
    assert training_budget(_loaded(tuned)).endswith(
        "from x (steps not recorded, minutes not recorded)")


def test_the_zero_shot_comparison_takes_the_learned_models_not_trained_on_rds():
    photo, dots, user = _entry({"dataset": PHOTO}), _entry({"dataset": DOTS}), _entry(None)
    user.trained_on = "unknown"  # a user's network without --trained-on
    sgbm = _entry(None)  # no checkpoint: trained on nothing
    plan = SimpleNamespace(available=[dots, photo, sgbm, user])
    assert zero_shot_entries(plan) == [photo, user]


def _params(kind: str = "dots", **vary) -> dict:
    """rdsgen parameters of texture ``kind``; ``vary``: field -> spread drawn per frame (a
    drawn texture keeps ``kind`` as its bound, as rdsgen writes it)."""
    fixed = {"texture": kind, "dot_size": 3}
    return {**fixed, "vary": vary} if vary else fixed


@pytest.mark.parametrize(("params", "domain", "dots"), [
    (_params(), "rds", True),
    (_params(dot_size={"range": [1, 4]}), "rds-random", True),
    (_params("photo2"), "photo2", False),
    (_params(texture={"choice": ["dots", "photo2"]}, noise={"range": [0.0, 8.0]}), "mix", True),
    (_params(texture={"choice": ["photo", "photo2"]}), "photo-mix", False),
])
def test_the_training_domain_is_named_by_its_textures_and_whether_statistics_vary(
        params, domain, dots):
    entry = _entry({"dataset": {"spec": "x.h5", "name": "rds", "params": params}})
    assert (entry.trained_on, entry.train_params) == (domain, params)
    assert saw_dots(entry.trained_on) is dots
    assert trained_text(entry) != domain  # every domain has words in the tables


def test_statistics_drawn_per_frame_are_noted_beside_the_protocol_1_table():
    drawn = _entry({"dataset": {"params": {**_params(dot_size={"range": [1, 4]},
                                                     dot_levels={"choice": [2, 4, 16]}),
                                           "dot_size": 4, "dot_levels": 16}}})
    fixed = _entry({"dataset": {"params": {**_params(), "dot_size": 1, "dot_levels": 2}}})
    test = SimpleNamespace(to_dict=lambda: {"texture": "dots", "dot_size": 3, "dot_levels": 2})
    note = _training_mismatch(SimpleNamespace(reference_params=test), [drawn, fixed])
    assert note == ("x was trained on statistics drawn per frame: dot_size 1:4, dot_levels "
                    "2,4,16. x was trained on RDS with dot_size=1.")


def test_the_learning_curve_reads_its_trend_from_the_last_two_validations():
    def curve(*epes):
        return {"val_curve": [{"step": 100 * (i + 1), "epe": e} for i, e in enumerate(epes)]}

    assert learning_curve(curve(3.0, 2.0, 1.98, 1.97)) == (
        "2.00 → 1.98 → 1.97 (steps 200-400): flat, -1% at the last")
    assert learning_curve(curve(2.0, 2.5)).endswith("rising, +25% at the last")
    assert learning_curve(curve(2.0)) == "2.00 (step 100): one validation"
    assert learning_curve({"step": 1}) == "not recorded" and learning_curve(None) == "–"


def test_a_user_network_and_a_checkpoint_of_one_are_users_and_say_where_their_weights_are():
    network = torch.nn.Conv2d(3, 1, 3)  # 28 parameters
    user = Entry("m:make", SimpleNamespace(source="factory", checkpoint=None, model=network,
                                           is_torch=True, max_disp=16))
    assert is_users(user.loaded)
    assert weights_text(user) == "a user's network (factory) with its own weights (28 parameters)"
    run = _loaded({"model": "m:make", "dataset": DOTS})
    assert is_users(run) and not is_users(_loaded({"model": "dicc", "dataset": DOTS}))
    assert weights_text(Entry("runs/m", run)) == (
        "checkpoint of a user's network, trained for disparities up to 66 px")
    scripted = Entry("m.pt", SimpleNamespace(source="torchscript", checkpoint=None,
                                             model=network, is_torch=True))
    assert weights_text(scripted) == ("a user's network (torchscript file, with the weights "
                                      "it holds)")
    sgbm = Entry("sgbm", SimpleNamespace(source="registry", checkpoint=None, model=object(),
                                          is_torch=False))
    assert not is_users(sgbm.loaded) and weights_text(sgbm).startswith("no weights")


def test_trained_on_takes_a_domain_key_with_an_optional_note():
    assert parse_trained_on({"a": "rds", "b": "nothing (hand-made features)",
                             "c": "kitti2015"}) == {
        "a": ("rds", ""), "b": ("nothing", "hand-made features"), "c": ("kitti2015", "")}
    entry = Entry("b", trained_on="nothing", trained_note="hand-made features")
    assert trained_text(entry) == "nothing (no learning) (hand-made features)"
