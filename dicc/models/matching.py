"""Displacement-invariant cost computation (paper section 3.2, eq. 2).

For every candidate shift s the right features are shifted so that the left feature at
(y, x) sits next to the right feature at (y, x - s); columns where x - s falls outside the
image are zeros. One network ``pair_cost(left, right_shifted) -> (N, h, w)`` with shared
weights scores each pair independently, so the cost slice of shift s depends on s only through
the shifted right features: shuffling, dropping or adding candidates leaves the other slices
untouched. Shifts are integers on the feature grid (1 cell = 3 pixels), in any order,
negative and non-contiguous ones included.

Two execution modes give the same result in eval mode:

- ``parallel``: all shifts go into the batch dimension at once (B * S pairs), as the paper ran
  it; memory grows with the number of shifts.
- ``chunked``: ``chunk_size`` shifts at a time, memory bounded by the chunk, so that
  Middlebury-size inputs with several hundred disparities fit.

BatchNorm: in parallel mode the pairs of every shift share one batch, so in training BN
normalises with statistics pooled over all candidates, mostly wrong matches, and the running
statistics describe that mixture. This keeps the permutation property (the statistics are
symmetric in the shifts) but couples the slices slightly during training: a slice then depends
on the set of candidates through the batch mean and variance. In eval mode BN is a fixed
per-channel affine map and every property holds exactly. Train in ``parallel`` mode:
``chunked`` mode in training normalises each chunk with its own statistics, which changes the
result with the chunk size.

Where to edit the network: the default ``lite`` Matching Net, dicc.models.lite_unet.LiteUNet,
or dicc 0.1's U-Net, dicc.models.unet.UNet (``matching_net``, ``MATCHING_NETS``; both are
dicc.models.unet.PairNet: their layers in ``__init__`` and ``forward_from_first``, the network
after its first conv). That is the one place: :class:`MatchingNet` only concatenates the
pair and runs it, and every implementation below runs the same modules, so an edit there (a
new layer, another activation, changed weights) changes the default path too;
tests/dicc/models/test_fast_matching.py and test_lite_matching.py keep them equal. The one
constraint is that the first layer (``PairNet.first_layer``) stays a stride-1 conv, the only
layer that sees the concatenated pair.

Three implementations of :meth:`MatchingNet.cost` (``matching_impl`` of DICC), equal up to
float rounding (summing 32 + 32 input channels instead of 64, folded BN):

- ``plain``: :meth:`MatchingNet.forward` on concat(left, shift(right, s)) for every shift s, as
  the paper writes it.
- ``split``: the first conv is linear in the concatenation, so it runs as a left half and a
  right half once per image pair (dicc.models.fast_matching.ShiftedPairConv, borders exact);
  each shift only adds two precomputed maps, then the rest of the U-Net
  (``forward_from_first``) runs. That layer is 20% of ``UNet``'s work per shift (36,864 of
  187,776 multiply-adds per cell), half of ``LiteUNet``'s (dicc.models.flops).
- ``fast``: ``split`` in channels_last (the layout oneDNN's and cuDNN's convolutions run
  natively) and, in eval mode without weight gradients, on ``UNet.inference_copy()``: BN
  folded into the convs and, on the CPU, each conv + ReLU one oneDNN call. The copy is derived
  from the live U-Net and rebuilt whenever a layer, weight or BN statistic changes.

Default: ``fast`` in training and in inference. On a 2-core CPU (1 x 3 x 96 x 192 input,
max_disp 48, DICC, best of 3 to 5 runs on a loaded machine) it was the quickest both ways:
training forward + backward 7.6 to 11.3 s against 10.6 to 11.9 s for ``plain`` (``split``
alone in the contiguous layout 10.5 to 16 s), eval forward 2.5 to 3.3 s against 3.4 to 4.5 s.
In training it runs the live modules, so gradients and BN statistics are those of ``plain``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dicc.models.fast_matching import ShiftedPairConv
from dicc.models.lite_unet import LiteUNet
from dicc.models.unet import PairNet, UNet

MATCHING_MODES = ("parallel", "chunked")
MATCHING_IMPLS = ("plain", "split", "fast")
# ``matching_net`` of DICC: the network on the concatenated pair (dicc.models.lite_unet).
MATCHING_NETS: dict[str, type[PairNet]] = {"unet": UNet, "lite": LiteUNet}

PairCost = Callable[[Tensor, Tensor], Tensor]


def as_shift_list(shifts: Sequence[int]) -> list[int]:
    """Check that ``shifts`` is a non-empty sequence of integers; return it as a list."""
    values = list(shifts.tolist() if isinstance(shifts, Tensor) else shifts)
    if not values:
        raise ValueError("shifts is empty: pass at least one candidate shift")
    for value in values:
        if isinstance(value, bool) or int(value) != value:
            raise ValueError(f"shifts must be integers on the feature grid, got {value!r}")
    return [int(value) for value in values]


def check_feature_pair(feat_left: Tensor, feat_right: Tensor) -> None:
    """Both feature maps must be (B, C, h, w) of one shape."""
    if feat_left.dim() != 4 or feat_left.shape != feat_right.shape:
        raise ValueError(
            f"left and right features must be (B, C, h, w) of one shape, got "
            f"{tuple(feat_left.shape)} and {tuple(feat_right.shape)}: compute both with the "
            "model's features() on images of one size"
        )


def shift_right_features(feat_right: Tensor, shifts: Sequence[int]) -> Tensor:
    """(B, C, h, w) -> (B, S, C, h, w) with out[:, i, :, y, x] = feat_right[:, :, y, x - s_i].

    Zeros where x - s_i lies outside [0, w).
    """
    shifts = as_shift_list(shifts)
    width = feat_right.shape[-1]
    before, after = max(0, max(shifts)), max(0, -min(shifts))
    padded = F.pad(feat_right, (before, after))
    return torch.stack([padded[..., before - s : before - s + width] for s in shifts], dim=1)


def _cost_of_shifts(
    pair_cost: PairCost, feat_left: Tensor, feat_right: Tensor, shifts: list[int]
) -> Tensor:
    batch, channels, height, width = feat_left.shape
    right = shift_right_features(feat_right, shifts)
    left = feat_left.unsqueeze(1).expand_as(right)
    flat = (batch * len(shifts), channels, height, width)
    cost = pair_cost(left.reshape(flat), right.reshape(flat))
    return cost.view(batch, len(shifts), height, width)


def match_candidates(
    pair_cost: PairCost,
    feat_left: Tensor,
    feat_right: Tensor,
    shifts: Sequence[int],
    mode: str = "parallel",
    chunk_size: int = 8,
) -> Tensor:
    """Cost volume (B, len(shifts), h, w) from features (B, C, h, w), one slice per shift in
    the given order, each computed by ``pair_cost`` on its (left, shifted right) pair."""
    check_feature_pair(feat_left, feat_right)
    return run_in_chunks(
        lambda chunk: _cost_of_shifts(pair_cost, feat_left, feat_right, chunk),
        shifts, mode, chunk_size,
    )


def run_in_chunks(
    cost_of_shifts: Callable[[list[int]], Tensor],
    shifts: Sequence[int],
    mode: str = "parallel",
    chunk_size: int = 8,
) -> Tensor:
    """(B, len(shifts), h, w) from ``cost_of_shifts(chunk) -> (B, len(chunk), h, w)``, called
    on all shifts at once (``parallel``) or on ``chunk_size`` of them at a time (``chunked``)."""
    shifts = as_shift_list(shifts)
    if mode == "parallel":
        return cost_of_shifts(shifts)
    if mode == "chunked":
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be at least 1, got {chunk_size}")
        chunks = [shifts[i : i + chunk_size] for i in range(0, len(shifts), chunk_size)]
        return torch.cat([cost_of_shifts(chunk) for chunk in chunks], dim=1)
    raise ValueError(f"unknown matching mode {mode!r}: use one of {', '.join(MATCHING_MODES)}")


def _signature(module: nn.Module) -> tuple:
    """What an inference copy of ``module`` depends on: its structure (a replaced or added
    layer changes a module's id or type) and its tensors (``_version`` counts in-place changes:
    optimizer steps, load_state_dict, BN statistics; ``data_ptr`` changes with ``.to()``)."""
    layers = tuple((name, type(m), id(m)) for name, m in module.named_modules())
    tensors = itertools.chain(module.parameters(), module.buffers())
    return layers, tuple((t.data_ptr(), t._version, t.dtype) for t in tensors)


class MatchingNet(nn.Module):
    """The 2D Matching Net: (left, shifted right) features (N, 32, h, w) each -> cost (N, h, w).

    A U-Net on the 64-channel concatenation of the pair, one of ``MATCHING_NETS`` (``unet``:
    dicc.models.unet.UNet, ``lite``: dicc.models.lite_unet.LiteUNet). :meth:`forward` scores
    one batch of pairs; :meth:`cost` scores every shift, by one of ``MATCHING_IMPLS``.
    """

    def __init__(self, net: str, feature_channels: int = 32) -> None:
        # No default net: DICCConfig.matching_net is the one default, passed in here.
        super().__init__()
        if net not in MATCHING_NETS:
            raise ValueError(f"unknown matching net {net!r}: use one of "
                             f"{', '.join(MATCHING_NETS)}")
        self.unet = MATCHING_NETS[net](in_channels=2 * feature_channels)

    def forward(self, left: Tensor, right_shifted: Tensor) -> Tensor:
        """The network as the paper writes it: the U-Net on concat(left, right_shifted)."""
        return self.unet(torch.cat([left, right_shifted], dim=1)).squeeze(1)

    def cost(
        self,
        feat_left: Tensor,
        feat_right: Tensor,
        shifts: Sequence[int],
        impl: str = "fast",
        mode: str = "parallel",
        chunk_size: int = 8,
    ) -> Tensor:
        """Cost volume (B, len(shifts), h, w) from features (B, C, h, w), slice i comparing
        left (y, x) with right (y, x - shifts[i]); ``impl`` and ``mode`` as in the module
        docstring. Every ``impl`` gives :meth:`forward` on each shifted pair, up to float
        rounding."""
        check_feature_pair(feat_left, feat_right)
        if impl == "plain":
            return match_candidates(self, feat_left, feat_right, shifts, mode, chunk_size)
        if impl not in MATCHING_IMPLS:
            raise ValueError(f"unknown matching impl {impl!r}: use one of "
                             f"{', '.join(MATCHING_IMPLS)}")
        shifts = as_shift_list(shifts)
        fast = impl == "fast"
        unet = self._inference_unet() if fast and self._may_fold() else self.unet
        first = ShiftedPairConv(unet.first_layer.weight, unet.first_layer.bias, feat_left,
                                feat_right, shifts, channels_last=fast)
        batch, _, height, width = feat_left.shape

        def cost_of_shifts(chunk: list[int]) -> Tensor:
            return unet.forward_from_first(first(chunk)).view(batch, len(chunk), height, width)

        return run_in_chunks(cost_of_shifts, shifts, mode, chunk_size)

    def _may_fold(self) -> bool:
        """Whether the folded inference copy may stand in for the U-Net: every layer in eval
        mode (BN fixed; a layer added in training mode keeps the live modules), no gradient to
        the weights asked for (the copy is detached from them), and not while torch.export
        traces (the copy would be a graph constant, not the module's weights)."""
        training = any(m.training for m in self.unet.modules())
        wants_weight_grad = torch.is_grad_enabled() and any(
            p.requires_grad for p in self.unet.parameters())
        return not (training or wants_weight_grad or torch.compiler.is_exporting())

    @torch.compiler.disable  # copying modules is Python bookkeeping, not graph work
    def _inference_unet(self) -> PairNet:
        """``self.unet.inference_copy()``, cached until a layer, weight or BN statistic of
        the U-Net changes."""
        signature = _signature(self.unet)
        cached = getattr(self, "_inference_cache", None)
        if cached is None or cached[0] != signature:
            # A tuple attribute, not a submodule: the copy stays out of state_dict and .to().
            cached = (signature, self.unet.inference_copy())
            self._inference_cache = cached
        return cached[1]
