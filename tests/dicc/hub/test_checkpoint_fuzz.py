"""Fuzzing the checkpoint loader: whatever the files hold, ``load_checkpoint`` returns a model
or raises a UsageError (one line), and never unpickles anything.

Inputs: random bytes; a valid checkpoint cut short; valid safetensors files whose ``dicc``
header is random JSON or a header naming a real model with random options; real tensors of a
tiny model with random damage (dropped, renamed, recast, reshaped, NaN); a random sidecar
beside weights without a header.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from unittest import mock

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.torch import save

import dicc
from dicc.errors import UsageError
from dicc.hub import checkpoint
from dicc.models.registry import list_models, model_options

TINY = dicc.build_model("dicc-norefine", max_disp=12)
STATE = {k: v.contiguous() for k, v in TINY.state_dict().items()}
FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=3),
    max_leaves=8,
)
option_names = (st.sampled_from(sorted({k for n in list_models() for k in model_options(n)}))
                | st.text(max_size=6))
option_values = json_values | st.integers(-5, 5000) | st.sampled_from(
    ["parallel", "chunked", "fast", "split", "plain", "none", "entropy", "pixels", "features"])


@st.composite
def headers(draw) -> object:
    """A ``dicc`` header: random JSON, or a real or random model name with random options."""
    if draw(st.booleans()):
        return draw(json_values)
    header = {"model": draw(st.sampled_from(list_models()) | json_values)}
    if draw(st.booleans()):
        header["options"] = draw(st.dictionaries(option_names, option_values, max_size=4)
                                 | json_values)
    return header


DTYPES = [torch.float32, torch.float16, torch.bfloat16, torch.int64, torch.int32, torch.uint8,
          torch.bool]


@st.composite
def tensors(draw) -> dict[str, torch.Tensor]:
    """The tiny model's state with a few tensors damaged, plus maybe a random extra one."""
    state = dict(STATE)
    keys = sorted(state)
    for key in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True)):
        damage = draw(st.sampled_from(["drop", "dtype", "shape", "nan", "inf"]))
        if damage == "drop":
            del state[key]
        elif damage == "dtype":
            state[key] = state[key].to(draw(st.sampled_from(DTYPES)))
        elif damage == "shape":
            state[key] = torch.zeros(draw(st.lists(st.integers(0, 3), max_size=3)))
        elif state[key].is_floating_point() and state[key].numel():
            state[key] = state[key].clone()
            state[key].view(-1)[0] = float("nan" if damage == "nan" else "inf")
    if draw(st.booleans()):
        shape = draw(st.lists(st.integers(0, 3), max_size=3))
        state[draw(st.text(min_size=1, max_size=8))] = torch.ones(shape,
                                                                 dtype=draw(st.sampled_from(DTYPES)))
    return state


def _load(path: Path) -> None:
    """Load `path`; anything but a model or a one-line UsageError fails, as does unpickling."""
    refuse = mock.Mock(side_effect=AssertionError("the loader unpickled something"))
    with mock.patch.object(pickle, "loads", refuse), mock.patch.object(pickle, "load", refuse), \
            mock.patch.object(torch, "load", refuse):
        try:
            model = checkpoint.load_checkpoint(path)
        except UsageError as err:
            assert "\n" not in str(err)
            return
    assert isinstance(model, torch.nn.Module) and not model.training
    assert all(bool(v.isfinite().all()) for v in model.state_dict().values()
               if v.is_floating_point())


@pytest.fixture(scope="module")
def valid_bytes(tmp_path_factory) -> bytes:
    folder = tmp_path_factory.mktemp("valid")
    checkpoint.save_checkpoint(TINY, folder / "ok")
    return (folder / "ok.safetensors").read_bytes()


@FUZZ
@given(data=st.binary(max_size=256))
def test_random_bytes(tmp_path, data):
    (tmp_path / "x.safetensors").write_bytes(data)
    _load(tmp_path / "x")


@FUZZ
@given(cut=st.integers(0, 4096), junk=st.binary(max_size=16))
def test_truncated_valid_file(tmp_path, valid_bytes, cut, junk):
    # The header comes first: cuts inside and just past it are where a parser stumbles.
    (tmp_path / "x.safetensors").write_bytes(valid_bytes[:cut] + junk)
    _load(tmp_path / "x")


@FUZZ
@given(header=headers(), state=tensors())
def test_valid_safetensors_with_random_header_and_tensors(tmp_path, header, state):
    payload = save(state, metadata={"dicc": json.dumps(header)})
    (tmp_path / "x.safetensors").write_bytes(payload)
    _load(tmp_path / "x")


@FUZZ
@given(sidecar=st.binary(max_size=64) | headers().map(lambda h: json.dumps(h).encode()))
def test_random_sidecar_beside_weights_without_header(tmp_path, sidecar):
    (tmp_path / "x.safetensors").write_bytes(save(STATE))
    (tmp_path / "x.json").write_bytes(sidecar)
    _load(tmp_path / "x")
