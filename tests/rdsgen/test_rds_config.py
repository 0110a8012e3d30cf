"""RDSParams: defaults, validation with one-line errors, JSON round trip."""

from __future__ import annotations

import dataclasses
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rdsgen import RDSParams
from rdsgen.config import LATER_DEFAULTS
from rdsgen.errors import UsageError


def test_defaults_are_the_documented_cpu_friendly_ones():
    p = RDSParams()
    assert (p.n, p.height, p.width, p.max_disp, p.min_disp, p.dot_size) == (
        2000, 256, 512, 64.0, 4.0, 3)
    assert (p.n_train, p.n_test) == (1800, 200)
    assert p.texture == "dots" and p.correlation == 1.0 and p.supersample >= 4


@pytest.mark.parametrize("bad, flag", [
    ({"n": 0}, "--n"),
    ({"n": -5}, "--n"),
    ({"max_disp": 512.0}, "--max-disp"),
    ({"max_disp": 0.0}, "--max-disp"),
    ({"min_disp": 70.0}, "--min-disp"),
    ({"min_disp": -1.0}, "--min-disp"),
    ({"dot_density": 0.0}, "--dot-density"),
    ({"dot_density": 1.01}, "--dot-density"),
    ({"dot_size": 0}, "--dot-size"),
    ({"dot_levels": 1}, "--dot-levels"),
    ({"noise": -1.0}, "--noise"),
    ({"contrast": 0.0}, "--contrast"),
    ({"correlation": 1.5}, "--correlation"),
    ({"texture": "cloth"}, "--texture"),
    ({"supersample": 2}, "--supersample"),
    ({"min_objects": 4, "max_objects": 2}, "--min-objects"),
    ({"max_slope": 1.5}, "--max-slope"),
    ({"test_fraction": 1.0}, "--test-fraction"),
    ({"height": 8}, "--height"),
    ({"noise": float("nan")}, "--noise"),
    ({"n": 2.5}, "--n"),
    ({"seed": "7"}, "--seed"),
    ({"seed": -1}, "--seed"),
])
def test_bad_values_give_one_line_errors_naming_the_option(bad, flag):
    with pytest.raises(UsageError) as info:
        RDSParams(**bad)
    message = str(info.value)
    assert flag in message and "\n" not in message


def test_integers_are_accepted_for_float_options():
    p = RDSParams(max_disp=48, noise=2)
    assert isinstance(p.max_disp, float) and p.max_disp == 48.0 and p.noise == 2.0


valid_params = st.builds(
    RDSParams,
    n=st.integers(1, 10_000), test_fraction=st.floats(0, 0.9), height=st.integers(16, 300),
    width=st.integers(64, 600), max_disp=st.floats(1, 63), min_disp=st.floats(0, 1),
    seed=st.integers(0, 2**63 - 1), dot_size=st.integers(1, 4), dot_density=st.floats(0.01, 1),
    dot_levels=st.integers(2, 256), noise=st.floats(0, 20), contrast=st.floats(0.1, 3),
    correlation=st.floats(-1, 1), texture=st.sampled_from(["dots", "photo"]),
)


@settings(max_examples=30, deadline=None)
@given(params=valid_params)
def test_json_round_trip_keeps_every_parameter(params):
    text = params.to_json()
    data = json.loads(text)
    # Fields added later (vary, photometric) are written only when they differ from the
    # default that renders as before them, so such params read and write as before.
    assert set(data) == {f.name for f in dataclasses.fields(RDSParams)} - set(LATER_DEFAULTS)
    assert RDSParams.from_json(text) == params


def test_from_json_rejects_unknown_and_missing_keys():
    data = RDSParams().to_dict()
    with pytest.raises(UsageError, match="unknown"):
        RDSParams.from_dict({**data, "sparkle": 1})
    del data["dot_size"]
    with pytest.raises(UsageError, match="dot_size"):
        RDSParams.from_dict(data)
    with pytest.raises(UsageError, match="JSON"):
        RDSParams.from_json("{not json")
