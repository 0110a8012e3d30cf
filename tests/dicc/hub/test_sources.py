"""Any network as a --model: package.module:factory, TorchScript and ONNX files, the adapter."""

from __future__ import annotations

import sys
import textwrap

import pytest
import torch

from dicc.errors import UsageError
from dicc.evaluation.runner import evaluate, open_dataset
from dicc.hub.adapter import StereoAdapter
from dicc.hub.resolve import resolve_model
from dicc.hub.sources import parse_factory_spec

NET = textwrap.dedent('''
    import torch
    from torch import nn

    class ShiftNet(nn.Module):
        """Predicts a constant disparity; needs inputs in multiples of 8."""
        input_multiple = 8

        def __init__(self, value=3.0, as_dict=False):
            super().__init__()
            self.value, self.as_dict = value, as_dict
            self.scale = nn.Parameter(torch.ones(()))

        def forward(self, left, right):
            assert left.shape[-1] % 8 == 0 and left.shape[-2] % 8 == 0
            # depends on the pixels (not only the shape), so that exports keep their inputs
            disp = self.scale * self.value * (left[:, :1] + right[:, :1] >= -1).float()
            return {"disp": disp, "entropy": disp[:, 0] * 0} if self.as_dict else disp

    def make(value=3.0, as_dict=False):
        return ShiftNet(value, as_dict)

    def not_a_network():
        return 42

    def answers_text():
        return lambda left, right: "a disparity"
''')


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    (tmp_path / "user_net.py").write_text(NET)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "user_net"
    sys.modules.pop("user_net", None)


def _pair(height=30, width=50):
    generator = torch.Generator().manual_seed(0)
    return [torch.rand(1, 3, height, width, generator=generator) for _ in range(2)]


def test_factory_options_are_typed():
    assert parse_factory_spec("a.b:make?value=2.5&as_dict=true&tag=x&n=3") == (
        "a.b", "make", {"value": 2.5, "as_dict": True, "tag": "x", "n": 3})
    with pytest.raises(UsageError, match="options are key=value"):
        parse_factory_spec("a.b:make?value")


def test_a_factory_network_is_padded_cropped_and_put_behind_the_interface(user_module):
    loaded = resolve_model(f"{user_module}:make?value=4")
    assert loaded.source == "factory" and isinstance(loaded.model, StereoAdapter)
    assert not loaded.has_entropy and not loaded.model.training
    out = loaded.model(*_pair())
    assert out["disp"].shape == (1, 30, 50) and torch.allclose(out["disp"], torch.tensor(4.0))
    with_entropy = resolve_model(f"{user_module}:make?as_dict=true")
    assert with_entropy.has_entropy


def test_torchscript_and_onnx_files_load_as_models(user_module, tmp_path):
    pytest.importorskip("onnxruntime")
    net = resolve_model(f"{user_module}:make?value=2").model.net
    scripted = tmp_path / "net.pt"
    torch.jit.save(torch.jit.trace(net, _pair(32, 48)), str(scripted))
    loaded = resolve_model(str(scripted))
    assert loaded.source == "torchscript"
    assert torch.allclose(loaded.model(*_pair(32, 48))["disp"], torch.tensor(2.0))
    onnx_path = tmp_path / "net.onnx"
    torch.onnx.export(net, tuple(_pair(32, 48)), str(onnx_path), input_names=["left", "right"],
                      output_names=["disp"], dynamo=False)
    onnx = resolve_model(str(onnx_path))
    assert onnx.source == "onnx" and onnx.model.cpu_only
    assert torch.allclose(onnx.model(*_pair(32, 48))["disp"], torch.tensor(2.0))


@pytest.mark.parametrize(("spec", "message"), [
    ("no_such_module_xyz:make", "cannot import no_such_module_xyz"),
    ("user_net:nothing", "user_net has no callable nothing"),
    ("user_net:make?colour=red", r"calling make\(\*\*\{'colour': 'red'\}\) failed"),
    ("user_net:not_a_network", "gave a int, which is not callable"),
    ("user_net:answers_text", "returned a str: return a"),
    ("nosuchmodel", "not a shipped name.*not a registry name.*not package.module:factory"),
])
def test_bad_specs_say_what_was_tried(user_module, spec, message):
    with pytest.raises(UsageError, match=message):
        resolve_model(spec)


def test_a_file_that_is_not_torchscript_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "weights.pt"
    torch.save({"w": torch.ones(2)}, bad)  # a pickled state dict, never unpickled
    with pytest.raises(UsageError, match="is not a TorchScript archive"):
        resolve_model(str(bad))


def test_a_wrong_output_shape_is_named():
    adapter = StereoAdapter(lambda left, right: left[:, :, :4, :4], "tiny")
    with pytest.raises(UsageError, match=r"tiny returned a disparity of shape \(1, 3, 4, 4\)"):
        adapter(*_pair())


def test_a_network_object_is_a_model_too(rds_file):
    def five(left, right):
        return torch.full(left.shape[:1] + left.shape[2:], 5.0)

    loaded = resolve_model(five)
    assert loaded.source == "python" and loaded.name == "function"
    result = evaluate(loaded, open_dataset(str(rds_file), "test"), warmup=0)
    assert result.pooled["all"]["epe"] > 0
