"""``dicc eval``: score a model on a dataset; print a table, write a JSON results file.

    dicc eval --model sgbm --data motorcycle
    dicc eval --model ssd --data rds.h5 --split test --limit 50 --out results.json
    dicc eval --model runs/dicc-rds --data kitti2015:/data/kitti --split val
    dicc eval --model dicc-rds --data kitti2015:/data/kitti --split test --kitti-submission sub/
    dicc eval --model sgbm --data "middlebury2014:/data/MiddEval3?resolution=full" --split train
    dicc eval --model sgbm --data rds.h5 --shard 2/4 --out part2.json   # part 2 of 4 (a machine)
    dicc eval --merge part1.json part2.json part3.json part4.json --out results.json

--model SPEC is name[?opts] | path | pkg.mod:fn[?opts]: a shipped or registry name (ssd,
'ssd?max_disp=24'; learnable models only with --allow-untrained), a checkpoint / run folder,
TorchScript or .onnx file, or your network's factory ('mynet:make?width=32').
--data is NAME[:ROOT][?key=value&...] (rds, sceneflow, kitti2012, kitti2015, middlebury2014,
eth3d, motorcycle, pairs; the options are the dataset's, e.g. resolution=full) or an rdsgen
.h5 file.
The JSON holds per-image metrics, per-image-mean and pooled aggregates per region (all, noc,
fg/bg where the data has a foreground mask), runtime per frame, peak memory, the model's
config and the engine and precision that ran it (null: the model as loaded), the dataset spec
and the package version.
"""

from __future__ import annotations

import argparse

from dicc.errors import UsageError
from dicc.precisions import default_engine

# The one spec grammar of --model (dicc.hub.resolve), for every command that takes one.
MODEL_HELP = ("name[?opts] | path | pkg.mod:fn[?opts]: a shipped or registry name, a "
              "checkpoint / run folder / TorchScript / .onnx file, or your network's factory")


def register(subparsers: argparse._SubParsersAction, name: str) -> None:
    parser = subparsers.add_parser(
        name, help="score a model on a dataset (metrics, runtime, memory)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add = parser.add_argument
    add("--model", metavar="SPEC", help=MODEL_HELP + " (required unless --merge)")
    add("--data", metavar="DATASET[:ROOT][?OPTIONS]",
        help="dataset spec, e.g. motorcycle or 'middlebury2014:DIR?resolution=full' (required "
        "unless --merge)")
    add("--split", default="test", help="dataset split (default test)")
    add("--max-disp", type=int, metavar="D",
        help="maximum disparity in pixels, for scoring and the model (default: the data's)")
    add("--out", metavar="FILE.json", help="write the results here (atomically)")
    add("--limit", type=int, default=0, metavar="N", help="evaluate the first N frames (0: all)")
    add("--device", default="auto", help="cpu, cuda, cuda:N or auto (default)")
    add("--warmup", type=int, default=1, metavar="N",
        help="untimed model calls on the first frame before timing (default 1)")
    add("--kitti-submission", metavar="DIR",
        help="also write DIR/disp_0/<frame>.png in the KITTI benchmark's format")
    add("--figures", metavar="DIR",
        help="also write disparity, error and entropy pictures per frame into DIR")
    add("--allow-untrained", action="store_true",
        help="accept a learnable model with fresh weights (for smoke tests)")
    add_shard_options(parser, "score only part K of N of the frames (contiguous, as rdsgen "
                      "splits them) into --out", "their JSON files")
    add_engine_options(parser)
    add_model_timeout(parser)
    parser.set_defaults(func=run)


def add_shard_options(parser: argparse.ArgumentParser, part: str, parts: str) -> None:
    """``--shard K/N`` (``part``: what a part scores) and ``--merge PART...`` (``parts``: what
    they are), for eval, robustness and report (dicc.evaluation.scoring.shards); the parser
    also learns its defaults, for :func:`refuse_beside_merge`."""
    parser.add_argument("--shard", metavar="K/N",
                        help=f"{part}, for --merge (docs/scale-out.md)")
    parser.add_argument("--merge", nargs="+", metavar="PART",
                        help=f"instead of scoring, join these --shard parts ({parts}) into "
                        "--out: the settings are the parts'")
    parser.set_defaults(default_of=parser.get_default)


# What --merge takes beside the parts: where the results go and how it runs, not what is scored.
MERGE_FLAGS = ("merge", "out", "device", "threads", "cache", "model_timeout", "func",
               "command", "default_of")


def refuse_beside_merge(args: argparse.Namespace, what: str) -> None:
    """UsageError naming every settings flag given beside ``--merge``: the parts' settings are
    the run's (``what``: the run, in the message), so another one would be ignored."""
    given = sorted(f"--{name.replace('_', '-')}" for name, value in vars(args).items()
                   if name not in MERGE_FLAGS and value != args.default_of(name))
    if given:
        raise UsageError(f"--merge takes {what}'s settings from its parts; drop "
                         f"{', '.join(given)}")


def add_model_timeout(parser: argparse.ArgumentParser) -> None:
    """``--model-timeout`` (dicc.errors.model_timeout), for eval, report and robustness."""
    parser.add_argument(
        "--model-timeout", type=float, metavar="SECONDS",
        help="stop a model call (its factory, its check at load, each frame) that runs "
        "longer: the model's failure, naming the frame it was on (exit 1); the property "
        "suites' --stereo-timeout is its counterpart (default: no bound)")


def add_engine_options(parser: argparse.ArgumentParser) -> None:
    """``--engine`` and ``--precision`` (dicc.hub.engines), for eval and predict: read them
    with :func:`engine_options`."""
    parser.add_argument(
        "--engine", metavar="ENGINE",
        help="run the model by auto (default, or $DICC_ENGINE: the engine measured fastest "
        "and as accurate for this model, built once and cached, else torch; it says so on "
        "stderr), torch (inference mode, autocast), compile (torch.compile), onnxruntime or "
        "openvino (the engines extra); given neither --engine nor --precision, a model for "
        "which auto picks torch runs as loaded")
    parser.add_argument(
        "--precision", metavar="P",
        help="the engine's precision: fp32 (default), bf16 (torch, compile, openvino), "
        "int8 (onnxruntime, openvino: post-training quantization), fp16 (CUDA)")


def engine_options(args: argparse.Namespace) -> tuple[str | None, str | None]:
    """(engine, precision) for dicc.hub.resolve.resolve_model from ``--engine`` and
    ``--precision``: a missing ``--engine`` is ``$DICC_ENGINE``'s (default ``auto``); with
    neither flag, ``auto`` means its graph engine or the model as loaded, and
    ``DICC_ENGINE=torch`` the model as loaded."""
    engine = args.engine or default_engine()
    if args.engine is None and args.precision is None and engine == "torch":
        return None, None
    return engine, args.precision


def run(args: argparse.Namespace) -> int:
    # Here, not at the top: every subcommand's parser is built on each call, and only the one
    # that runs should pay for importing torch and its code.
    from dicc.evaluation.scoring.runner import EvalConfig, format_table, merge_eval, run_eval

    if args.merge:
        refuse_beside_merge(args, "the evaluation")
        result = merge_eval(args.merge, args.out)
    else:
        missing = [flag for flag, value in (("--model", args.model), ("--data", args.data))
                   if value is None]
        if missing:
            raise UsageError(f"{' and '.join(missing)} required: name the model and the data "
                             "to score (or --merge the parts of a sharded run)")
        engine, precision = engine_options(args)
        result = run_eval(EvalConfig(
            model=args.model, data=args.data, split=args.split, max_disp=args.max_disp,
            out=args.out, limit=args.limit, device=args.device, warmup=args.warmup,
            kitti_submission=args.kitti_submission, figures=args.figures,
            allow_untrained=args.allow_untrained, engine=engine,
            precision=precision, model_timeout=args.model_timeout, shard=args.shard,
        ), progress=True)
    print(f"{result.model['spec']} on {result.dataset['spec']} ({result.dataset['split']}, "
          f"{result.dataset['evaluated']} of {result.dataset['frames']} frames)")
    print(format_table(result))
    if args.out:
        print(f"results: {args.out}")
    return 0
