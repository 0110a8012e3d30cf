"""The one model interface every tool consumes, and the adapter that puts any network behind it.

A stereo network, the project's or a user's, is anything callable as ``net(left, right)`` with
left and right (B, 3, H, W) float tensors in [0, 1] that returns either a (B, H, W) disparity
in pixels (left view, Middlebury/KITTI convention: left (y, x) matches right (y, x - d)) or a
dict with ``disp`` (B, H, W) and optionally ``entropy`` (B, H, W, nats) and ``cost``
(B, D', h, w). A (B, 1, H, W) disparity is accepted too.

Optional capabilities are discovered, never demanded:

- ``max_disp`` (int, pixels): the largest disparity the network searches;
- ``input_multiple`` (or the project's ``pad_multiple``): the harness pads the pair at the
  bottom/right (replicating edge pixels) to multiples of it and crops the outputs back;
- ``min_size``: the smallest image side the network accepts;
- ``features(image)`` + ``matching_cost(feat_left, feat_right, shifts)``: unlocks the
  displacement-invariance suite (``dicc.evaluation.invariance_suite``);
- ``cpu_only`` (True for OpenCV's SGBM and ONNX Runtime sessions): where it runs.

:class:`StereoAdapter` wraps such a network so that every tool (eval, predict, report, bench,
both property suites) calls it the same way: ``adapter(left, right) -> dict`` with ``disp``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from dicc.errors import UsageError
from dicc.models.inputs import pad_to_multiple

OUTPUT_KEYS = ("disp", "entropy", "cost")


class StereoAdapter(nn.Module):
    """Any stereo network behind the one interface: ``adapter(left, right) -> dict``.

    ``net``: the network (an ``nn.Module``, a TorchScript module or any callable); ``label``:
    how messages name it; ``max_disp``: its range in pixels when the network does not say.
    """

    def __init__(self, net: Any, label: str, max_disp: int | None = None) -> None:
        super().__init__()
        if not callable(net):
            raise UsageError(f"{label} gave a {type(net).__name__}, which is not callable: "
                             "return a torch.nn.Module whose forward takes (left, right)")
        self.net = net
        self.label = label
        declared = getattr(net, "max_disp", None)
        self.max_disp = int(declared) if isinstance(declared, int | float) else max_disp
        multiple = getattr(net, "input_multiple", getattr(net, "pad_multiple", 1))
        self.input_multiple = int(multiple) if isinstance(multiple, int) and multiple > 0 else 1
        min_size = getattr(net, "min_size", 1)
        self.min_size = int(min_size) if isinstance(min_size, int) else 1
        self.cpu_only = bool(getattr(net, "cpu_only", False))

    def __repr__(self) -> str:
        # One line: failure messages name the network, they do not print its module tree.
        return f"StereoAdapter({self.label})"

    @property
    def has_matching_cost(self) -> bool:
        """Whether the network exposes ``features`` and ``matching_cost`` (invariance suite)."""
        return callable(getattr(self.net, "features", None)) and callable(
            getattr(self.net, "matching_cost", None)
        )

    def features(self, image: Tensor) -> Tensor:
        return self.net.features(image)

    def matching_cost(self, feat_left: Tensor, feat_right: Tensor, shifts) -> Tensor:
        return self.net.matching_cost(feat_left, feat_right, shifts)

    def forward(self, left: Tensor, right: Tensor) -> dict[str, Tensor]:
        """(B, 3, H, W) pair in [0, 1] -> dict with ``disp`` (B, H, W) pixels (and the
        network's ``entropy`` / ``cost`` when it gives them)."""
        height, width = left.shape[-2:]
        if min(height, width) < self.min_size:
            raise ValueError(f"{self.label} needs images of at least {self.min_size} px a side, "
                             f"got {height}x{width}: use larger images")
        if self.input_multiple > 1:
            left, right = (pad_to_multiple(x, self.input_multiple) for x in (left, right))
        return self.outputs(self.net(left, right), height, width)

    def outputs(self, raw: Any, height: int, width: int) -> dict[str, Tensor]:
        """The network's raw output as the output dict, cropped to (height, width)."""
        out = dict(raw) if isinstance(raw, dict) else {"disp": raw}
        if not isinstance(out.get("disp"), Tensor):
            raise UsageError(f"{self.label} returned {_describe(raw)}: return a (B, H, W) "
                             "disparity tensor or a dict with 'disp'")
        disp = out["disp"]
        if disp.dim() == 4 and disp.shape[1] == 1:
            disp = disp[:, 0]
        if disp.dim() != 3 or disp.shape[-2] < height or disp.shape[-1] < width:
            raise UsageError(f"{self.label} returned a disparity of shape {tuple(disp.shape)} "
                             f"for a {height}x{width} input: return (B, H, W) at the input size")
        result = {"disp": disp[..., :height, :width].float()}
        if isinstance(out.get("entropy"), Tensor):
            result["entropy"] = out["entropy"][..., :height, :width]
        if isinstance(out.get("cost"), Tensor):
            result["cost"] = out["cost"]
        return result


def _describe(value: Any) -> str:
    if isinstance(value, dict):
        return f"a dict with keys {sorted(map(str, value))}"
    if isinstance(value, Tensor):
        return f"a tensor of shape {tuple(value.shape)}"
    return f"a {type(value).__name__}"


def probe_outputs(adapter: StereoAdapter, device: torch.device) -> set[str]:
    """The output keys the adapted network gives, from one call on a small random pair."""
    side = max(adapter.min_size, adapter.input_multiple, 32)
    size = (side, 2 * side)
    generator = torch.Generator().manual_seed(0)
    pair = [torch.rand(1, 3, *size, generator=generator).to(device) for _ in range(2)]
    with torch.inference_mode():
        return set(adapter(*pair))
