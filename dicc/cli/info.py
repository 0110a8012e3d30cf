"""``dicc info``: parameter counts of every model and of each of its parts, beside the paper's;
for the models named, also what each can do (its capabilities: range, input multiple,
smallest side, outputs, gradients, exposed matching cost, where it runs); with ``--gflops``,
the GFLOPs of one forward at 384x1280 (the size the field states a network's cost at).

    dicc info                    # all registry models, plain text
    dicc info dicc baseline3d    # some models
    dicc info psmnet --gflops    # and its GFLOPs at 384x1280, searching 192 px (slow: a forward)
    dicc info mypkg.mynet:make   # a user's network (or a checkpoint, a run folder, a shipped name)
    dicc info --markdown         # a Markdown table (docs/models.md)
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from dicc.errors import UsageError

if TYPE_CHECKING:  # the CLI imports torch only in the subcommand that runs
    from dicc.hub.contract import Capabilities
    from dicc.hub.resolve import LoadedModel

# The paper's counts (Tables "Computational resource comparison" and "Quantitative results
# on SceneFlow"), keyed by (model, part); its DICC stands beside both Matching Nets (``dicc``
# is ``dicc-lite``, sized by the paper's cost per level rather than by its parameters).
PAPER_PARAMS: dict[tuple[str, str], float] = {
    **{(name, "total"): 1.70e6 for name in ("dicc", "dicc-unet", "dicc-lite")},
    **{(name, "matching"): 1.16e6 for name in ("dicc", "dicc-unet", "dicc-lite")},
    ("baseline3d", "total"): 4.26e6,
    ("baseline3d", "matching"): 3.84e6,
    # Their papers' totals (the DICC paper's table gives PSMNet's too); built at width 16, half
    # the papers' channels, they have about a quarter (5.22M and 6.91M here at width 32).
    ("psmnet", "total"): 5.22e6,
    ("gwcnet", "total"): 6.82e6,
    # Their papers' totals. StereoNet is built at its paper's width; DispNetC and RAFT-Stereo at a
    # quarter of their papers' widths (width 16 and 32), so about 1/16 of the parameters.
    ("stereonet", "total"): 0.36e6,
    ("dispnetc", "total"): 38e6,
    ("raft-stereo", "total"): 11.23e6,
}


REGISTRY_MAX_DISP = 192  # px: the range registry models are built at unless told


@dataclass(frozen=True)
class InfoConfig:
    """``models``: specs as ``--model`` takes them (empty: every registry model);
    ``max_disp``: the range to build them at (None: a checkpoint's own, 192 px for a
    registry model, a user's network's own or 192); ``gflops``: also count the named
    models' FLOPs of one forward at :data:`dicc.evaluation.scoring.flops.SIZE`."""

    models: list[str] = field(default_factory=list)
    max_disp: int | None = None
    markdown: bool = False
    gflops: bool = False


@dataclass(frozen=True)
class ParamRow:
    model: str
    part: str
    params: int
    paper: float | None

    @property
    def deviation(self) -> float | None:
        return None if self.paper is None else self.params / self.paper - 1


@dataclass(frozen=True)
class CapabilityRow:
    """What model ``model`` can do (:class:`dicc.hub.contract.Capabilities`), as text cells."""

    model: str
    architecture: str
    max_disp: str
    input_multiple: str
    min_size: str
    outputs: str
    differentiable: str
    matching_cost: str
    runs_on: str


CAPABILITY_HEADER = ["model", "architecture", "range (px)", "input multiple", "min side (px)",
                     "outputs", "gradients", "matching cost", "runs on"]


@dataclass(frozen=True)
class GflopsRow:
    """GFLOPs of one forward of model ``model`` (built for ``max_disp`` px) on a pair of
    ``size`` (H, W); None with the ``reason`` where it is not counted or could not run there."""

    model: str
    max_disp: int
    gflops: float | None
    size: tuple[int, int]
    reason: str = ""


def model_rows(config: InfoConfig) -> tuple[list[ParamRow], list[CapabilityRow], list[GflopsRow]]:
    """One ``total`` row per model, then one row per direct submodule (its parts); and, for
    the models named in ``config.models``, their capabilities and (``config.gflops``) the
    GFLOPs of one forward at :data:`dicc.evaluation.scoring.flops.SIZE`, counted by
    :func:`~dicc.evaluation.scoring.flops.forward_flops` (2 per multiply-add, nothing for
    elementwise work)."""
    # Here, not at the top: every subcommand's parser is built on each call, and only the one
    # that runs should pay for importing torch and its code.
    from dicc.evaluation.scoring import flops
    from dicc.hub import resolve, shipped
    from dicc.models import layers, registry

    rows, capabilities, gflops = [], [], []
    for name in config.models or registry.list_models():
        if config.models:
            given = config.max_disp
            if given is None and name in registry.list_models():
                given = REGISTRY_MAX_DISP
            loaded = resolve.resolve_model(name, given, "cpu", allow_untrained=True)
            model, torch_module = loaded.model, loaded.is_torch
            architecture, label = shipped.architecture_text(name, loaded.checkpoint,
                                                            loaded.source)
            capabilities.append(_capability_row(name, label, loaded.capabilities))
            if config.gflops:
                gflops.append(_gflops_row(name, loaded, flops.forward_flops, flops.SIZE))
        else:
            architecture, torch_module = name, True
            model = registry.build_model(name, max_disp=config.max_disp or REGISTRY_MAX_DISP)
        # An ONNX graph has no torch parameters to count.
        parts = [("total", model), *model.named_children()] if torch_module else []
        for part, module in parts:
            count = layers.count_parameters(module)
            rows.append(ParamRow(name, part, count, PAPER_PARAMS.get((architecture, part))))
    return rows, capabilities, gflops


def _gflops_row(name: str, loaded: LoadedModel,
                count: Callable[[LoadedModel, tuple[int, int]], int],
                size: tuple[int, int]) -> GflopsRow:
    """The GFLOPs of one forward of `loaded` on a pair of `size` (H, W) as `count` counts
    them (FLOPs); not counted where torch runs none of its work."""
    if not loaded.is_torch:
        return GflopsRow(name, loaded.max_disp, None, size, "not counted: it runs no torch "
                         "operators (an ONNX graph)")
    try:
        return GflopsRow(name, loaded.max_disp, count(loaded, size) / 1e9, size)
    except UsageError as err:
        return GflopsRow(name, loaded.max_disp, None, size,
                         f"cannot run at {size[0]}x{size[1]}: {err}")


def _capability_row(name: str, architecture: str, capabilities: Capabilities) -> CapabilityRow:
    """`capabilities` (:class:`dicc.hub.contract.Capabilities`) of model `name`, a network of
    `architecture` (a registry name, with the tag of a shipped name), as cells."""
    outputs = ", ".join(sorted(capabilities.outputs, key=lambda key: (key != "disp", key)))
    if capabilities.num_candidates:
        outputs = outputs.replace("entropy", f"entropy (over {capabilities.num_candidates})")
    return CapabilityRow(
        name, architecture, str(capabilities.max_disp), str(capabilities.input_multiple),
        str(capabilities.min_size), outputs, "yes" if capabilities.differentiable else "no",
        "exposed" if capabilities.matching_cost else "no",
        "CPU only" if capabilities.runs_on == "cpu" else "any device")


def _cells(row: ParamRow, first: bool) -> list[str]:
    paper = "" if row.paper is None else f"{row.paper / 1e6:.2f}M"
    deviation = "" if row.deviation is None else f"{100 * row.deviation:+.1f}%"
    return [row.model if first else "", row.part, f"{row.params:,}", paper, deviation]


def format_rows(rows: list[ParamRow], markdown: bool) -> str:
    """The rows as an aligned text table or a Markdown table."""
    header = ["model", "part", "parameters", "paper", "vs paper"]
    body = [_cells(row, i == 0 or rows[i - 1].model != row.model) for i, row in enumerate(rows)]
    return _table(header, body, [False, False, True, True, True], markdown)


def format_capabilities(rows: list[CapabilityRow], markdown: bool) -> str:
    """The capability rows as an aligned text table or a Markdown table."""
    body = [[getattr(row, f.name) for f in dataclasses.fields(row)] for row in rows]
    return _table(CAPABILITY_HEADER, body, [False] * 2 + [True] * 3 + [False] * 4, markdown)


def format_gflops(rows: list[GflopsRow], markdown: bool) -> str:
    """The GFLOPs rows as an aligned text table or a Markdown table."""
    height, width = rows[0].size
    body = [[row.model, str(row.max_disp),
             row.reason if row.gflops is None
             else f"{row.gflops:,.2f}" if row.gflops else "0 (no torch work to count)"]
            for row in rows]
    return _table(["model", "range (px)", f"GFLOPs {height}x{width}"], body,
                  [False, True, True], markdown)


def _table(header: list[str], body: list[list[str]], right: list[bool], markdown: bool) -> str:
    """`header` over `body` as aligned text (columns flagged in `right` to the right) or
    Markdown (those columns right-aligned)."""
    if markdown:
        rule = "|" + "".join("---:|" if flag else "---|" for flag in right)
        return "\n".join(["| " + " | ".join(cells) + " |" for cells in [header]] + [rule]
                         + ["| " + " | ".join(cells) + " |" for cells in body])
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
    return "\n".join(
        "  ".join((str.rjust if right[i] else str.ljust)(cell, widths[i])
                  for i, cell in enumerate(cells)).rstrip()
        for cells in [header, *body]
    )


def register(subparsers: argparse._SubParsersAction, name: str) -> None:
    parser = subparsers.add_parser(
        name,
        help="parameter counts per model and part",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("models", nargs="*", metavar="MODEL",
                        help="models to list, as --model takes them: a registry or shipped name, "
                        "a checkpoint or run folder, package.module:factory[?k=v] (default: "
                        "every registry model)")
    parser.add_argument("--max-disp", type=int,
                        help="maximum disparity, pixels (default: 192 for registry models, a "
                        "checkpoint's own)")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    parser.add_argument("--gflops", action="store_true",
                        help="also count the GFLOPs of one forward at 384x1280 of each model "
                        "named (a forward at that size each: seconds to minutes on a CPU)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.max_disp is not None and args.max_disp <= 0:
        raise UsageError(f"--max-disp must be a positive number of pixels, got {args.max_disp}")
    config = InfoConfig(models=args.models, max_disp=args.max_disp, markdown=args.markdown,
                        gflops=args.gflops)
    if config.gflops and not config.models:
        raise UsageError("--gflops counts the models named (a forward at 384x1280 each): "
                         "dicc info MODEL... --gflops")
    rows, capabilities, gflops = model_rows(config)
    print(format_rows(rows, config.markdown) if rows else
          "no parameters to count: the models named hold no torch modules")
    if capabilities:
        print()
        print(format_capabilities(capabilities, config.markdown))
    if gflops:
        print()
        print(format_gflops(gflops, config.markdown))
    return 0
