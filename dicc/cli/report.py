"""``dicc report``: a self-contained HTML page (and a Markdown twin) on how the models
generalize: the paper's RDS table under both protocols, cross-domain tables, robustness
sweeps, pictures with cost curves, and parameters / runtime / memory. It trains nothing.

    dicc report --quick                                   # a small report
    dicc report --out report/                             # the full report
    dicc report --models dicc-rds runs/my-run ssd sgbm --data kitti2015:/data/kitti
    dicc report --rds rds.h5 --resume                     # the test split of rds.h5; continue
    dicc report --quick --shard 2/4 --out part2/          # part 2 of 4 (another machine)
    dicc report --merge part1/ part2/ part3/ part4/ --out report/
    dicc report --models dicc-rds sgbm --rds heldout.h5 --robustness-json rob/robustness.json

Writes OUT/report.html (pictures embedded, opens offline), OUT/report.md with
OUT/report_files/*.png, OUT/report.json (every number), OUT/verdict.md (the verdict's table
alone, with the command that reproduces it) and OUT/results/*.json (one file per
evaluation, reused by --resume). Generated RDS frames are cached in --cache. On a CPU that
other jobs share, --threads 1 is often much faster than torch's default.

A model whose code fails (its factory or forward raises, exits or outlives --model-timeout)
costs the report nothing but its own cells, which say why; the report is written, then each
failed model's first error is printed (one line each) and the exit code is 1.

--trained-on SPEC=KEY (or SPEC='KEY (note)') says what a network without a dicc checkpoint
was trained on, KEY one of rds, rds-random, mix (random dots with labels: protocol 1's table),
photo, photo2, photo-mix, nothing, unknown, or a dataset's name (sceneflow, kitti2015, ...).
"""

from __future__ import annotations

import argparse

from dicc.cli import print_error
from dicc.cli.eval import add_model_timeout, add_shard_options, refuse_beside_merge


def register(subparsers: argparse._SubParsersAction, name: str) -> None:
    parser = subparsers.add_parser(
        name, help="write the generalization report (HTML + Markdown)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add = parser.add_argument
    add("--out", default="report", metavar="DIR", help="report folder (default report/)")
    add("--models", "--model", nargs="+", metavar="SPEC",
        help="models to score: shipped or registry names, checkpoints, package.module:factory, "
        "TorchScript or ONNX files (default: every shipped checkpoint + ssd + sgbm)")
    add("--data", action="append", default=[], metavar="DATASET[:ROOT]",
        help="also score on this benchmark (repeatable), e.g. kitti2015:/data/kitti")
    add("--data-split", metavar="SPLIT", help="split of --data datasets (default train)")
    add("--rds", metavar="FILE.h5",
        help="use the test split of this rdsgen file as the RDS test set")
    add("--quick", action="store_true",
        help="64x128 frames, 2 test frames and 1 per other cell, 2 corruptions, one "
        "attack budget on both views: about a minute")
    add("--frames", type=int, metavar="N",
        help="frames of the protocol test set (12; quick 2)")
    add("--domain-frames", type=int, metavar="N",
        help="frames per other table domain (4; quick 1)")
    add("--sweep-frames", type=int, metavar="N", help="frames per sweep point (2; quick 1)")
    add("--sweep-points", type=int, metavar="N", help="points per sweep axis (2..7; 2)")
    add("--height", type=int,
        help="height of generated RDS frames (default: the training data's, at most 128; "
        "quick 64)")
    add("--width", type=int,
        help="width of generated RDS frames (default: the training data's, at most 256; "
        "quick 128)")
    add("--real-scale", type=int, metavar="F",
        help="downscale real pairs by F (4; quick 8)")
    add("--no-motorcycle", action="store_true", help="leave out the Motorcycle pair")
    add("--seed", type=int, help="seed of the generated frames (default 1000)")
    add("--cache", metavar="DIR",
        help="folder for generated RDS frames (default $XDG_CACHE_HOME/dicc/report)")
    add("--resume", action="store_true",
        help="reuse the evaluations already stored in OUT/results")
    add("--model-label", action="append", default=[], metavar="SPEC=LABEL",
        help="name of a model's row in the tables (repeatable; SPEC is the first part "
        "before an = that is one of the models, so LABEL may hold =)")
    add("--trained-on", action="append", default=[], metavar="SPEC=KEY",
        help="what a model was trained on, for a network without a dicc checkpoint: a "
        "training domain key (listed above), optionally 'KEY (note)' (split as --model-label)")
    add("--corruptions", nargs="+", metavar="NAME",
        help="corruptions of section 4a (default: gaussian_noise defocus_blur fog "
        "jpeg_compression, one per family)")
    add("--severities", nargs="+", type=int, metavar="S", help="their severities (2 4; quick 3)")
    add("--corruption-frames", type=int, metavar="N",
        help="frames per corruption cell (5; quick 1; 0: no corruption section)")
    add("--eps", nargs="+", type=float, metavar="E",
        help="attack budgets in 1/255 of the image range (2 8; quick 4)")
    add("--pgd-steps", type=int, metavar="N", help="PGD iterations (2; quick 1)")
    add("--attack-frames", type=int, metavar="N",
        help="frames per attack cell, at half size (5; quick 1; 0: no attack section)")
    add("--cue-frames", type=int, metavar="N",
        help="cue-conflict frames of the monocular-reliance section (8; quick 3; 0: none)")
    add("--verdict-frames", type=int, metavar="N",
        help="random-dot frames of the verdict's matching-suite figures (8; quick 5; >= 5; "
        "0: no verdict section)")
    add("--invariance-examples", type=int, metavar="N",
        help="hypothesis examples per property of the verdict's invariance run on each "
        "model with an exposed matching cost (3; quick 0: none)")
    add("--robustness-json", metavar="FILE",
        help="a robustness.json of dicc robustness: the verdict's mCE and attack columns")
    add("--gflops", action=argparse.BooleanOptionalAction, default=None,
        help="count each model's FLOPs at 384x1280 for the verdict, one forward at that size "
        "(default yes; quick no)")
    add("--allow-untrained", action="store_true",
        help="score registry models with fresh weights (e.g. an architecture before training)")
    add_shard_options(parser, "score only part K of N of the report's cells into "
                      "OUT/part.json", "folders or part.json files")
    add("--device", help="cpu, cuda, cuda:N or auto (default)")
    add("--threads", type=int, help="torch CPU threads (0: torch's default)")
    add_model_timeout(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Here, not at the top: every subcommand's parser is built on each call, and only the one
    # that runs should pay for importing torch and its code.
    from dicc.evaluation.report.run import ReportConfig, run_report

    if args.merge:
        refuse_beside_merge(args, "the report")
    config = ReportConfig.preset(
        args.quick, out=args.out, models=tuple(args.models or ()), data=tuple(args.data),
        data_split=args.data_split, rds=args.rds, frames=args.frames,
        domain_frames=args.domain_frames,
        sweep_frames=args.sweep_frames, sweep_points=args.sweep_points, height=args.height,
        width=args.width, real_scale=args.real_scale,
        motorcycle=False if args.no_motorcycle else None, seed=args.seed, cache=args.cache,
        resume=args.resume or None, device=args.device, threads=args.threads,
        labels=tuple(args.model_label), trained_on=tuple(args.trained_on),
        corruptions=tuple(args.corruptions) if args.corruptions else None,
        severities=tuple(args.severities) if args.severities else None,
        corruption_frames=args.corruption_frames, eps=tuple(args.eps) if args.eps else None,
        pgd_steps=args.pgd_steps, attack_frames=args.attack_frames, cue_frames=args.cue_frames,
        verdict_frames=args.verdict_frames, invariance_examples=args.invariance_examples,
        robustness=args.robustness_json, allow_untrained=args.allow_untrained or None,
        gflops=args.gflops,
        model_timeout=args.model_timeout, shard=args.shard, merge=tuple(args.merge or ()),
    )
    result = run_report(config)
    if "part" in result.paths:
        print(f"report part {config.shard}: {result.paths['part']} ({result.evaluations} "
              f"evaluations, {result.seconds:.0f} s); merge the parts with --merge")
        return max((print_error(args, err) for err in result.failures), default=0)
    reused = f", {result.reused} reused" if result.reused else ""
    print(f"report: {result.paths['html']} and {result.paths['markdown']} "
          f"({result.evaluations} evaluations{reused}, {result.seconds:.0f} s)")
    return max((print_error(args, err) for err in result.failures), default=0)
