"""Faster execution of the Matching Net, equal to the plain one (``matching_impl`` of DICC).

- ``plain``: the network as the paper writes it (dicc.models.matching.match_candidates): for every
  shift s, concat(left, shift(right, s)) goes through the whole U-Net.
- ``split``: the U-Net's first conv is linear in its input, so on the concatenation it is
  conv_L(left) + conv_R(shift(right, s)), and conv_R commutes with the shift away from the
  image border. Both halves run once per image pair instead of once per shift; each shift only
  adds two precomputed maps. That layer is 20% of the net's work per shift (36,864 of 187,776
  multiply-adds per cell). It is the only layer that sees the concatenated input: the skip of
  level 0 carries that layer's output (after BN and ReLU), not the input, and the layer has
  stride 1, so no phase sampling is needed.
- ``fast``: ``split``, plus channels_last activations (the layout oneDNN's and cuDNN's
  convolutions run natively) and, in eval mode, an inference copy of the net: BN folded into
  the convs, and on the CPU each conv + ReLU one oneDNN call (see :func:`inference_copy`).

Border, exactly: the plain conv at output column x reads shifted-right columns x-1, x, x+1,
where the shifted-out ones are zeros and columns outside [0, w) are the conv's zero padding.
conv_R evaluated on the zero-extended right features at column x - s reproduces that for every
interior x; at x = 0 and x = w - 1 the padding tap must be left out, so those two columns take
conv_R with that kernel column removed (no subtraction, so the slice of shift s never reads a
right column it does not see, bit for bit). All paths agree up to float rounding: summing 32 + 32
input channels instead of 64, and folding BN into the weights.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from dicc.models.matching import as_shift_list, check_feature_pair, run_in_chunks
from dicc.models.unet import UNet

MATCHING_IMPLS = ("plain", "split", "fast")


class ShiftedPairConv:
    """``conv(cat(left, shift(right, s)))`` for any integer shift s, from convolutions that
    run once: conv_L on the left features and conv_R (with border variants) on the right.

    ``weight`` (C_out, 2C, k, k), ``bias`` (C_out,) or None; stride 1, padding k // 2 (the
    "same" conv of dicc.models.layers). Features (B, C, h, w); ``shifts`` bounds the shifts that
    ``__call__`` accepts (any subset, in any order, repeats included).
    """

    def __init__(
        self,
        weight: Tensor,
        bias: Tensor | None,
        feat_left: Tensor,
        feat_right: Tensor,
        shifts: Sequence[int],
        channels_last: bool = False,
    ) -> None:
        channels = feat_left.shape[1]
        kernel = weight.shape[-1]
        if weight.shape[1] != 2 * channels or kernel % 2 == 0 or weight.shape[-2] != kernel:
            raise ValueError(
                f"weight {tuple(weight.shape)} is not an odd square conv on 2 x {channels} "
                "channels"
            )
        self.pad = kernel // 2
        self.width = feat_left.shape[-1]
        shifts = as_shift_list(shifts)
        self.margin = max(0, *shifts, *(-s for s in shifts))
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        left = feat_left.contiguous(memory_format=self.memory_format)
        right = feat_right.contiguous(memory_format=self.memory_format)
        weight_left, weight_right = weight[:, :channels], weight[:, channels:]
        self.left = F.conv2d(left, weight_left, bias, padding=self.pad)
        # Border output columns x < pad and x >= w - pad each drop the kernel columns that
        # fall into the conv's padding; every other column uses the whole kernel. Segments
        # (variant, x0, x1) cover the output columns 0..w-1 in order. Written without ranges
        # over the width, so that torch.export can keep the width symbolic.
        pad, width = self.pad, self.width
        taps = torch.arange(-pad, pad + 1, device=weight.device)
        if width >= 2 * pad:
            columns = [(j, taps >= -j) for j in range(pad)]
            columns += [(width - pad + j, taps < pad - j) for j in range(pad)]
        else:  # narrower than the kernel: every column is a border column
            columns = [(x, (x + taps >= 0) & (x + taps < width)) for x in range(width)]
        masks = [torch.ones_like(taps, dtype=torch.bool)] + [keep for _, keep in columns]
        self.right = [self._right_conv(right, weight_right * m.to(weight.dtype)) for m in masks]
        self.segments = [(i + 1, x, x + 1) for i, (x, _) in enumerate(columns)]
        if width >= 2 * pad:
            self.segments.insert(pad, (0, pad, width - pad))

    def _right_conv(self, right: Tensor, weight: Tensor) -> Tensor:
        """conv_R at columns u = -pad - margin .. w - 1 + pad + margin of the zero-extended
        right features (zeros beyond the columns where it can be non-zero)."""
        pad = self.pad
        full = F.conv2d(F.pad(right, (2 * pad, 2 * pad)), weight, padding=(pad, 0))
        return F.pad(full, (self.margin, self.margin)).contiguous(memory_format=self.memory_format)

    def __call__(self, shifts: Sequence[int]) -> Tensor:
        """(B * len(shifts), C_out, h, w), shift-major within each batch element like
        dicc.models.matching: row b * S + i holds batch element b at shifts[i]."""
        shifts = as_shift_list(shifts)
        batch, out_channels, height, width = self.left.shape
        origin = self.pad + self.margin  # index of column u = 0 in the right maps
        starts = []
        for shift in shifts:
            if abs(shift) > self.margin:
                raise ValueError(f"shift {shift} is outside the {self.margin} cells prepared for")
            starts.append(origin - shift)
        needs_grad = torch.is_grad_enabled() and (
            self.left.requires_grad or self.right[0].requires_grad)
        if needs_grad or torch.compiler.is_compiling():
            # Autograd cannot see through out=, and graphs (torch.compile, export) should not
            # scatter into a buffer: build the shifted maps, then add.
            shifted = torch.stack([
                torch.cat([self.right[v][..., a + x0 : a + x1] for v, x0, x1 in self.segments], -1)
                for a in starts
            ], dim=1)
            summed = self.left.unsqueeze(1) + shifted
            return summed.reshape(batch * len(shifts), out_channels, height, width)
        # One pass per shift: each slice is written once, straight into the batch.
        dtype = self.left.dtype  # conv outputs, so both sides have it
        if self.memory_format is torch.channels_last:
            buffer = self.left.new_empty((batch, len(shifts), height, width, out_channels),
                                         dtype=dtype).permute(0, 1, 4, 2, 3)
        else:
            buffer = self.left.new_empty((batch, len(shifts), out_channels, height, width),
                                         dtype=dtype)
        for i, start in enumerate(starts):
            for v, x0, x1 in self.segments:
                torch.add(self.left[..., x0:x1], self.right[v][..., start + x0 : start + x1],
                          out=buffer[:, i, ..., x0:x1])
        return buffer.reshape(batch * len(shifts), out_channels, height, width)


class ConvReLU(nn.Module):
    """``relu(conv(x))`` of a conv with bias. On the CPU one oneDNN call runs the ReLU as the
    conv's post-op (no extra pass over the output), with the weights cast once per dtype
    (autocast would cast them on every call); elsewhere plain conv then ReLU."""

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        self.conv = conv
        self._cast: dict[torch.dtype, tuple[Tensor, Tensor | None]] = {}

    def forward(self, x: Tensor) -> Tensor:
        conv = self.conv
        dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else x.dtype
        if (x.device.type != "cpu" or dtype not in (torch.float32, torch.bfloat16)
                or not torch.backends.mkldnn.is_available()):
            return F.relu(conv(x), inplace=True)
        if torch.compiler.is_compiling():  # the compiler folds the casts itself
            weight = conv.weight.to(dtype)
            bias = None if conv.bias is None else conv.bias.to(dtype)
        else:
            if dtype not in self._cast:
                bias = None if conv.bias is None else conv.bias.to(dtype)
                self._cast[dtype] = (conv.weight.to(dtype), bias)
            weight, bias = self._cast[dtype]
        return torch.ops.mkldnn._convolution_pointwise(
            x.to(dtype), weight, bias, conv.padding, conv.stride, conv.dilation, conv.groups,
            "relu", [], "",
        )


def inference_copy(unet: UNet, channels_last: bool = True) -> UNet:
    """An eval-only copy of ``unet`` (BN in eval mode), without gradients: every BN folded
    into the conv before it (the conv gains a bias), conv + ReLU blocks as :class:`ConvReLU`,
    weights in channels_last. ``level0`` stays (conv, Identity, ReLU): ShiftedPairConv runs
    its conv."""
    folded = copy.deepcopy(unet).requires_grad_(False)
    for name, block in list(folded.named_modules()):
        if not (isinstance(block, nn.Sequential) and len(block) > 1
                and isinstance(block[1], nn.modules.batchnorm._BatchNorm)):
            continue
        block[0] = fuse_conv_bn_eval(block[0], block[1])
        block[1] = nn.Identity()
        if name != "level0" and len(block) == 3 and isinstance(block[2], nn.ReLU):
            block[0], block[2] = ConvReLU(block[0]), nn.Identity()
    if channels_last:
        folded = folded.to(memory_format=torch.channels_last)
    return folded


def _signature(module: nn.Module) -> tuple:
    # A tensor's _version counts its in-place changes (optimizer steps, load_state_dict,
    # BN statistics) and data_ptr changes with .to(): together they tell a stale copy.
    tensors = itertools.chain(module.parameters(), module.buffers())
    return tuple((t.data_ptr(), t._version, t.dtype) for t in tensors)


@torch.compiler.disable  # copying modules is Python bookkeeping, not graph work
def cached_inference_copy(owner: nn.Module, unet: UNet) -> UNet:
    """:func:`inference_copy` of ``unet``, cached on ``owner`` until a weight or BN statistic
    changes."""
    signature = _signature(unet)
    cached = getattr(owner, "_inference_unet", None)
    if cached is None or cached[0] != signature:
        # A tuple attribute, not a submodule: the copy stays out of state_dict and .to().
        cached = (signature, inference_copy(unet))
        owner._inference_unet = cached
    return cached[1]


def split_matching_cost(
    matching: nn.Module,
    feat_left: Tensor,
    feat_right: Tensor,
    shifts: Sequence[int],
    mode: str = "parallel",
    chunk_size: int = 8,
    fast: bool = False,
) -> Tensor:
    """The Matching Net's cost volume (B, len(shifts), h, w) with the first layer split
    (``fast``: also channels_last and folded BN), equal to dicc.models.matching.match_candidates of
    the same ``matching`` (a dicc.models.matching.MatchingNet) up to float rounding.

    BN is folded only in eval mode and when no gradient to the weights is asked for, since
    the folded copy is detached from them; otherwise the live modules run, so training works.
    """
    check_feature_pair(feat_left, feat_right)
    shifts = as_shift_list(shifts)
    unet: UNet = matching.unet
    wants_weight_grad = torch.is_grad_enabled() and any(p.requires_grad for p in unet.parameters())
    if fast and not unet.training and not wants_weight_grad and not torch.compiler.is_exporting():
        unet = cached_inference_copy(matching, unet)
    conv, after_conv = unet.level0[0], unet.level0[1:]
    first = ShiftedPairConv(conv.weight, conv.bias, feat_left, feat_right, shifts,
                            channels_last=fast)
    batch, _, height, width = feat_left.shape

    def cost_of_shifts(chunk: list[int]) -> Tensor:
        decoded = unet.decode_from_level0(after_conv(first(chunk)))[0]
        return unet.out(decoded).view(batch, len(chunk), height, width)

    return run_in_chunks(cost_of_shifts, shifts, mode, chunk_size)
