"""``dicc train``: train or fine-tune a model; resume a run; many processes under torchrun.

    dicc train --model dicc --data rds.h5 --out runs/dicc-rds --steps 2000
    dicc train --config my-run.toml --set lr=3e-4 --set crop=[96,192]
    dicc train --resume runs/dicc-rds                 # after Ctrl-C, SIGTERM or --stop-after
    dicc train --model dicc-unet --data kitti2015:/data/kitti --init dicc-photo --out runs/ft
    dicc train --model mypkg.mynet:make?width=32 --data rds.h5 --out runs/mine   # your network
    torchrun --nproc_per_node 2 -m dicc train ...     # data-parallel, rank 0 writes

Settings, lowest precedence first: defaults, --config FILE, the flags below, --set KEY=VALUE
(any field of dicc.train.config.TrainConfig). With --resume the run's own config.toml is the
base instead of --config.
"""

from __future__ import annotations

import argparse
import sys

from dicc.errors import UsageError
from dicc.precisions import PRECISIONS
from dicc.train.config import (
    SCHEDULES,
    TrainConfig,
    apply,
    for_resume,
    parse_overrides,
    read_file,
)

# flag dest -> TrainConfig field, for the flags that set one field each.
_FLAGS = (
    "model", "data", "val_data", "out", "lr", "schedule", "warmup", "batch_size", "crop",
    "steps", "epochs", "max_disp", "augment", "seed", "eval_interval", "eval_frames",
    "num_workers", "device", "precision", "deterministic", "init", "threads", "profile",
    "stop_after", "time_limit",
)


def register(subparsers: argparse._SubParsersAction, name: str) -> None:
    parser = subparsers.add_parser(
        name, help="train or fine-tune a model",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    # Every flag defaults to None (= not given), so that only given flags override the file.
    add = parser.add_argument
    add("--config", metavar="FILE", help="TOML (or YAML, JSON) file of settings")
    add("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="set any config field, e.g. --set lr=3e-4 --set model_options.x=1 (repeatable)")
    add("--resume", metavar="RUN", help="continue the run in folder RUN from its last checkpoint")
    add("--model", help="model name (dicc, dicc-norefine, dicc-refine, dicc-warp, dicc-unet, "
        "dicc-lite, baseline3d, regression, ...; dicc-unet is the net of the shipped DICC "
        "weights), or your torch network as package.module:factory[?key=value&...]")
    add("--data", metavar="SPEC", help="training data: rds.h5, kitti2015:/path, ...")
    add("--val-data", metavar="SPEC", help="validation data (default: --data's val split; none)")
    add("--out", metavar="RUN", help="run folder (default runs/train)")
    add("--init", metavar="CKPT", help="fine-tune from a checkpoint, run folder or shipped name")
    add("--lr", type=float, help="peak learning rate (Adam)")
    add("--schedule", choices=SCHEDULES, help="learning-rate schedule")
    add("--warmup", type=int, metavar="STEPS", help="linear warm-up steps")
    add("--batch-size", type=int, help="samples per step and process")
    add("--crop", type=int, nargs=2, metavar=("H", "W"), help="training crop size")
    add("--steps", type=int, help="optimizer steps (overrides --epochs)")
    add("--epochs", type=int, help="passes over the training split")
    add("--max-disp", type=int, help="maximum disparity in pixels (0: the data's own)")
    add("--augment", action=argparse.BooleanOptionalAction, default=None,
        help="photometric augmentation (strengths: --set brightness=0.2 ...)")
    add("--seed", type=int, help="seed of initialisation, data order and augmentation")
    add("--eval-interval", type=int, metavar="STEPS", help="steps between evaluations (0: end)")
    add("--eval-frames", type=int, metavar="N", help="validation frames (0: all)")
    add("--num-workers", type=int, help="DataLoader worker processes")
    add("--device", help="cpu, cuda, cuda:N or auto")
    add("--precision", choices=PRECISIONS, help="fp32, bf16 autocast (CPU or CUDA), fp16 (CUDA)")
    add("--deterministic", action=argparse.BooleanOptionalAction, default=None,
        help="deterministic algorithms (resumed runs match uninterrupted ones bit for bit)")
    add("--threads", type=int, help="torch CPU threads (0: torch's default)")
    add("--profile", action="store_true", default=None,
        help="print the share of step time spent in data, forward, backward and update")
    add("--stop-after", type=int, metavar="STEPS",
        help="stop with a resumable checkpoint after this many steps of this invocation")
    add("--time-limit", type=float, metavar="MIN",
        help="stop with a resumable checkpoint after this many minutes of this invocation's "
             "wall clock (validations and checkpoints count)")
    parser.set_defaults(func=run)


def resolve(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig that the command line asks for."""
    if args.resume:
        if args.config:
            raise UsageError("--resume uses the run's own config.toml; drop --config "
                             "(change single settings with --set KEY=VALUE)")
        cfg = for_resume(args.resume)
    else:
        cfg = TrainConfig()
        if args.config:
            cfg = apply(cfg, read_file(args.config), args.config)
    flags = {name: getattr(args, name) for name in _FLAGS if getattr(args, name) is not None}
    if args.resume and "out" in flags:
        raise UsageError("--resume continues in its own folder; drop --out")
    cfg = apply(cfg, flags, "command line")
    return apply(cfg, parse_overrides(args.overrides), "--set").validate()


def run(args: argparse.Namespace) -> int:
    cfg = resolve(args)  # first: a bad setting is refused before torch is imported
    # Here, not at the top: every subcommand's parser is built on each call, and only the one
    # that runs should pay for importing torch and its code.
    from dicc.train.loop import TrainingDiverged, WorkerLost
    from dicc.train.run import train

    try:
        result = train(cfg)
    except (TrainingDiverged, WorkerLost) as err:
        print(f"dicc train: error: {err}", file=sys.stderr)
        return 1
    # Stopped by a signal: the shell's convention 128 + signal; by --stop-after/--time-limit: 0.
    return 128 + result.signal if result.status == "stopped" and result.signal else 0
