"""``dicc report``: a self-contained HTML page (and a Markdown twin) on how the models
generalize: the paper's RDS table under both protocols, cross-domain tables, robustness
sweeps, pictures with cost curves, and parameters / runtime / memory. It trains nothing.

    dicc report --quick                                   # a couple of minutes on a laptop CPU
    dicc report --out report/                             # the full report
    dicc report --models dicc-rds runs/my-run ssd sgbm --data kitti2015:/data/kitti
    dicc report --rds rds.h5 --resume                     # the test split of rds.h5; continue

Writes OUT/report.html (pictures embedded, opens offline), OUT/report.md with
OUT/report_files/*.png, OUT/report.json (every number) and OUT/results/*.json (one file per
evaluation, reused by --resume). Generated RDS frames are cached in --cache. On a CPU that
other jobs share, --threads 1 is often much faster than torch's default.
"""

from __future__ import annotations

import argparse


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
        help="small frames, 3 frames per domain, 3 sweep points: a couple of minutes")
    add("--frames", type=int, metavar="N", help="frames per table domain (20; quick 3)")
    add("--sweep-frames", type=int, metavar="N", help="frames per sweep point (8; quick 2)")
    add("--sweep-points", type=int, metavar="N", help="points per sweep axis (7; quick 3)")
    add("--height", type=int, help="height of generated RDS frames (default: training data's)")
    add("--width", type=int, help="width of generated RDS frames (default: training data's)")
    add("--real-scale", type=int, metavar="F",
        help="downscale real pairs by F (1; quick 4)")
    add("--no-motorcycle", action="store_true", help="leave out the Motorcycle pair")
    add("--seed", type=int, help="seed of the generated frames (default 1000)")
    add("--cache", metavar="DIR",
        help="folder for generated RDS frames (default $XDG_CACHE_HOME/dicc/report)")
    add("--resume", action="store_true",
        help="reuse the evaluations already stored in OUT/results")
    add("--model-label", action="append", default=[], metavar="SPEC=LABEL",
        help="name of a model's row in the tables (repeatable)")
    add("--trained-on", action="append", default=[], metavar="SPEC=TEXT",
        help="what a model was trained on, for a network without a dicc checkpoint")
    add("--device", help="cpu, cuda, cuda:N or auto (default)")
    add("--threads", type=int, help="torch CPU threads (0: torch's default)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Here, not at the top: every subcommand's parser is built on each call, and only the one
    # that runs should pay for importing torch and its code.
    from dicc.evaluation.report.run import ReportConfig, run_report

    config = ReportConfig.preset(
        args.quick, out=args.out, models=tuple(args.models or ()), data=tuple(args.data),
        data_split=args.data_split, rds=args.rds, frames=args.frames,
        sweep_frames=args.sweep_frames, sweep_points=args.sweep_points, height=args.height,
        width=args.width, real_scale=args.real_scale,
        motorcycle=False if args.no_motorcycle else None, seed=args.seed, cache=args.cache,
        resume=args.resume or None, device=args.device, threads=args.threads,
        labels=tuple(args.model_label), trained_on=tuple(args.trained_on),
    )
    result = run_report(config)
    reused = f", {result.reused} reused" if result.reused else ""
    print(f"report: {result.paths['html']} and {result.paths['markdown']} "
          f"({result.evaluations} evaluations{reused}, {result.seconds:.0f} s)")
    return 0
