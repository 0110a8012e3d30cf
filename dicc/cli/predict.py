"""``dicc predict``: disparity for any rectified image pair, with pictures and raw maps.

    dicc predict left.png right.png --model runs/dicc-rds --pfm --entropy
    dicc predict --data motorcycle --model sgbm --out motorcycle.png
    dicc predict scenes/ --model ssd --out-dir predictions --npy
    dicc predict 'scenes/*_left.png' --model ssd --out-dir predictions

--model SPEC is name[?opts] | path | pkg.mod:fn[?opts] (as for dicc eval): a shipped or
registry name, a checkpoint / run folder, TorchScript or .onnx file, or your network's factory.

Writes a colour-mapped disparity PNG with a colour bar (--out, default disp.png), and on
request the raw disparity in pixels as PFM / NPY and the entropy map (cost-volume models) as
a confidence picture. --pfm, --npy and --entropy alone write beside --out (or into
--out-dir); with a value they name the file. A folder or glob of pairs (left/right,
im0/im1, image_2/image_3, ... naming) writes OUT_DIR/<frame>.png etc. (default OUT_DIR:
predictions/).

Before predicting, feature matches between the views check that the pair looks rectified and
that its disparities fit --max-disp; afterwards, a prediction piled up at --max-disp is
flagged. These only warn (--no-check skips them).
"""

from __future__ import annotations

import argparse
import sys

from dicc.cli.eval import MODEL_HELP, add_engine_options, engine_options


def register(subparsers: argparse._SubParsersAction, name: str) -> None:
    parser = subparsers.add_parser(
        name, help="predict disparity for image pairs (pictures, PFM, NPY, entropy)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add = parser.add_argument
    add("inputs", nargs="*", metavar="INPUT",
        help="LEFT RIGHT image files, a folder of pairs, or a glob of left images")
    add("--data", metavar="DATASET[:ROOT]", help="predict a dataset's frames instead")
    add("--split", default="test", help="split of --data (default test)")
    add("--limit", type=int, default=0, metavar="N", help="first N pairs only (0: all)")
    add("--model", metavar="SPEC", help=MODEL_HELP + " (default dicc-rds)")
    add("--max-disp", type=int, metavar="D",
        help="maximum disparity in pixels (default: the checkpoint's, else 192)")
    add("--out", metavar="FILE.png", help="colour disparity picture (default disp.png)")
    add("--pfm", nargs="?", const="", metavar="FILE.pfm", help="also write raw disparity as PFM")
    add("--npy", nargs="?", const="", metavar="FILE.npy", help="also write raw disparity as NPY")
    add("--entropy", nargs="?", const="", metavar="FILE.png",
        help="also write the entropy (confidence) picture")
    add("--out-dir", metavar="DIR", help="folder for the outputs of several pairs")
    add("--device", default="auto", help="cpu, cuda, cuda:N or auto (default)")
    add("--no-check", dest="check", action="store_false",
        help="skip the rectification and disparity-range checks")
    add("--allow-untrained", action="store_true",
        help="accept a learnable model with fresh weights (for smoke tests)")
    add_engine_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Here, not at the top: every subcommand's parser is built on each call, and only the one
    # that runs should pay for importing torch and its code.
    from dicc.evaluation.scoring.predict import DEFAULT_MODEL, PredictConfig, predict

    engine, precision = engine_options(args)
    config = PredictConfig(
        inputs=tuple(args.inputs), data=args.data, split=args.split,
        model=DEFAULT_MODEL if args.model is None else args.model,  # '' is refused, not the default
        max_disp=args.max_disp, out=args.out, pfm=args.pfm, npy=args.npy,
        entropy=args.entropy, out_dir=args.out_dir, limit=args.limit, device=args.device,
        check=args.check, allow_untrained=args.allow_untrained, engine=engine,
        precision=precision,
    )
    for result in predict(config):
        for warning in result.warnings:
            print(f"dicc predict: warning: {result.source}: {warning}", file=sys.stderr)
        low, high = result.disp_range
        files = ", ".join(str(p) for p in result.outputs.written())
        print(f"{result.frame}: {result.shape[1]}x{result.shape[0]}, disparity "
              f"{low:.1f}-{high:.1f} px -> {files}")
    return 0
