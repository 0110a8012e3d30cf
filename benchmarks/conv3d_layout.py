"""One CPU training step of the 3D-aggregation networks with their 3D convolutions' weights as
built (contiguous) and in channels_last_3d (:func:`dicc.models.layers.conv3d_channels_last`,
what ``dicc train`` does on the CPU), interleaved in one process, so that the ratio is of one
machine at one moment.

    python benchmarks/conv3d_layout.py                       # the zoo budget's step
    python benchmarks/conv3d_layout.py --models baseline3d --batch 2 --crop 128 256 --steps 6

A step: forward, smooth-L1 loss against a random disparity, backward and an Adam update, fp32,
on random views of the given batch and crop (the zoo budget's: 4 x 96x192, max_disp 66, the
disparity range of its data). The two copies start from the same seed-0 weights; one warm-up
step each, then ``--steps`` alternating steps; the table gives each one's fastest step and
median. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from dicc import build_model
from dicc.models.layers import conv3d_channels_last

MODELS = ("baseline3d", "psmnet", "gwcnet", "stereonet")


def train_step(model: nn.Module, optimizer: torch.optim.Optimizer, left: torch.Tensor,
               right: torch.Tensor, target: torch.Tensor) -> float:
    """Seconds of one training step of ``model`` on views (B, 3, H, W), target (B, H, W) px."""
    start = time.perf_counter()
    disp = model(left, right)["disp"].reshape(target.shape)
    nn.functional.smooth_l1_loss(disp, target).backward()
    optimizer.step()
    optimizer.zero_grad()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="+", default=list(MODELS))
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--crop", type=int, nargs=2, default=[96, 192], metavar=("H", "W"))
    parser.add_argument("--max-disp", type=int, default=66)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    generator = torch.Generator().manual_seed(0)
    left, right = (torch.rand(args.batch, 3, *args.crop, generator=generator) for _ in "lr")
    target = torch.rand(args.batch, *args.crop, generator=generator) * args.max_disp
    print("| model | steps | as built: best, median s | channels_last_3d: best, median s "
          "| speed-up (best) |\n|---|---:|---:|---:|---:|")
    for name in args.models:
        runs = {}
        for layout in ("as built", "channels_last_3d"):
            torch.manual_seed(0)
            model = build_model(name, max_disp=args.max_disp).train()
            if layout != "as built":
                conv3d_channels_last(model)
            runs[layout] = (model, torch.optim.Adam(model.parameters(), 1e-4), [])
            train_step(*runs[layout][:2], left, right, target)  # warm-up
        for _ in range(args.steps):
            for model, optimizer, times in runs.values():
                times.append(train_step(model, optimizer, left, right, target))
        plain, fast = (runs[layout][2] for layout in runs)
        print(f"| {name} | {args.steps} | {min(plain):.2f}, {statistics.median(plain):.2f} | "
              f"{min(fast):.2f}, {statistics.median(fast):.2f} | {min(plain) / min(fast):.2f}x |")


if __name__ == "__main__":
    main()
