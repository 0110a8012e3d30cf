"""Evaluate one model over one dataset: per-image and pooled metrics per region, the
photometric error that needs no ground truth, runtime per frame and peak memory, behind
``dicc eval``.

Regions: ``all`` (every valid pixel), ``noc`` (non-occluded), and where the sample has a
foreground mask (KITTI 2015) ``fg`` and ``bg`` (valid and not foreground). Aggregates:
``per_image_mean`` (the mean of each image's metric) and ``pooled`` (every scored pixel of
the dataset at once, as the KITTI devkit does). ``photometric``: the left view against the
right view warped by the prediction (:mod:`dicc.evaluation.scoring.photometric`), on every frame,
labelled or not, so that real pairs without ground truth are scored too.

Runtime is the model call alone (inputs already on the device), after ``warmup`` untimed
calls on the first frame, with ``torch.cuda.synchronize`` around it on a GPU. Peak memory is
``torch.cuda.max_memory_allocated`` on a GPU, and the resident-set high-water mark of the
process on the CPU (reset at the start of the evaluation where Linux allows it).
"""

from __future__ import annotations

import datetime
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, astuple, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from dicc import __version__
from dicc.datasets import (
    DatasetError,
    RDSDataset,
    dataset_from_spec,
    write_kitti_png,
)
from dicc.datasets.base import StereoDataset
from dicc.datasets.io import atomic_write_bytes
from dicc.datasets.registry import data_paths
from dicc.datasets.sample import Sample
from dicc.devices import autocast, pick_device, synchronize
from dicc.errors import UsageError, checked_timeout, model_call, model_timeout
from dicc.evaluation.scoring import visualize
from dicc.evaluation.scoring.metrics import (
    KEYS,
    NONFINITE,
    PooledMetrics,
    mean_per_image,
    nonfinite_warning,
    to_numpy,
)
from dicc.evaluation.scoring.overlap import shared_frames_warning
from dicc.evaluation.scoring.photometric import NO_PIXELS, Reprojection, reprojection
from dicc.evaluation.scoring.shards import (
    check_parts,
    manifest,
    parse_shard,
    read_part,
    scored_settings,
)
from dicc.files import check_target, refuse_onto_inputs, write_json
from dicc.hub.checkpoint import model_files
from dicc.hub.contract import Capabilities, max_entropy
from dicc.hub.resolve import LoadedModel, resolve_model
from dicc.models.stereo import round_max_disp

try:
    import resource  # POSIX only: the peak resident set where /proc has none
except ImportError:  # Windows
    resource = None

FORMAT = "dicc-eval/1"
REGIONS = ("all", "noc", "fg", "bg")

# Called once per frame with the sample, the (H, W) prediction in pixels and the model's
# outputs; used to write submissions and pictures.
Sink = Callable[[Sample, np.ndarray, dict[str, torch.Tensor]], None]


@dataclass(frozen=True)
class EvalConfig:
    """One ``dicc eval`` run. ``max_disp`` None: the dataset's own range (the checkpoint's
    own for the model); ``limit`` 0: every frame; ``device``: cpu, cuda, cuda:N or auto."""

    model: str
    data: str
    split: str = "test"
    max_disp: int | None = None
    out: str | None = None
    limit: int = 0
    device: str = "auto"
    warmup: int = 1
    kitti_submission: str | None = None
    figures: str | None = None
    allow_untrained: bool = False
    engine: str | None = None  # dicc.hub.engines engine (None: the model as loaded)
    precision: str | None = None  # the engine's precision (None: fp32)
    model_timeout: float | None = None  # seconds a model call may take (None: no bound)
    shard: str | None = None  # K/N: score part K of N of the frames (scoring.shards)

    def validate(self) -> EvalConfig:
        if self.shard is not None:
            parse_shard(self.shard)
            if not self.out:
                raise UsageError(f"--shard {self.shard} writes its part to --out: name the "
                                 "part's file, e.g. --out part1.json")
        if self.limit < 0:
            raise UsageError(f"--limit must be >= 0 (0: every frame), got {self.limit}")
        if self.warmup < 0:
            raise UsageError(f"--warmup must be >= 0, got {self.warmup}")
        check_max_disp(self.max_disp)
        checked_timeout(self.model_timeout)
        return self


def check_max_disp(max_disp: int | None) -> int | None:
    """`max_disp` (pixels; None: the model's or data's own) if positive: the one rule of
    eval and predict, where a 0 would otherwise silently mean the default."""
    if max_disp is not None and max_disp <= 0:
        raise UsageError(f"--max-disp must be a positive number of pixels, got {max_disp}; "
                         "omit it for the model's own")
    return max_disp


def check_output(path: str | Path, flag: str, folder: bool = False) -> Path:
    """`path` if a file (`folder`: a folder of files) can be written there later, so that a
    bad ``flag`` (``--out`` ...) stops a run before its work, not after: a regular file or a
    new path (:func:`dicc.files.check_target`; for `folder`, a folder or a new path) below a
    writable folder. One-line UsageError otherwise."""
    path = Path(path).expanduser()
    if not folder:
        check_target(path)
    elif path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path} is a file, not a folder: name a folder")
    above = path if folder else path.parent
    while not above.exists():  # atomic_write creates the missing folders
        above = above.parent
    if not above.is_dir():
        raise UsageError(f"{flag} {path}: {above} is a file, not a folder; choose another path")
    # os.access says yes to root everywhere except on read-only file systems.
    if not os.access(above, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: cannot write into {above}; choose a writable folder")
    return path


@dataclass
class EvalResult:
    """Everything ``dicc eval`` reports; :meth:`to_json` is the results file."""

    per_image: list[dict[str, Any]]
    per_image_mean: dict[str, dict[str, float]]
    pooled: dict[str, dict[str, float]]
    runtime: dict[str, Any]
    memory: dict[str, Any]
    # {"pooled": ..., "per_image_mean": ...} of the photometric error (l1, ssim_l1, in_view)
    photometric: dict[str, dict[str, float]] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)
    dataset: dict[str, Any] = field(default_factory=dict)
    environment: dict[str, Any] = field(default_factory=dict)
    # What pools this part with others: per region PooledMetrics.state(), each frame's
    # Reprojection; written in a shard's file only.
    tally: dict[str, Any] = field(default_factory=dict)

    @property
    def scored(self) -> bool:
        """True when any frame had ground truth to score."""
        return any(n for row in self.per_image for n in row["pixels"].values())

    def nonfinite_warning(self, label: str) -> str | None:
        """The one-line warning when the model (``label``) predicted NaN or inf at scored
        pixels (region ``all``), which the metrics counted as wrong; None when it did not."""
        scored = sum(row["pixels"].get("all", 0) for row in self.per_image)
        return nonfinite_warning(label, int(self.pooled.get("all", {}).get(NONFINITE, 0)), scored)

    # The keys of to_json() beside the environment's facts.
    DOCUMENT_KEYS = ("format", "model", "dataset", "aggregate", "photometric", "runtime",
                     "memory", "per_image", "shard", "tally")

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            **self.environment,
            "model": self.model,
            "dataset": self.dataset,
            "aggregate": {"per_image_mean": self.per_image_mean, "pooled": self.pooled},
            "photometric": self.photometric,
            "runtime": self.runtime,
            "memory": self.memory,
            "per_image": self.per_image,
        }


# ---------------------------------------------------------------------------- pieces


def open_dataset(spec: str, split: str, max_disp: float | None = None) -> StereoDataset:
    """The dataset that ``spec`` (``NAME[:ROOT][?key=value&...]`` or an rdsgen .h5 path)
    names."""
    return dataset_from_spec(spec, split=split, max_disp=max_disp)


def region_masks(sample: Sample) -> dict[str, torch.Tensor]:
    """The (H, W) bool masks of the regions this sample can be scored on."""
    masks = {"all": sample["valid"], "noc": sample["noc"]}
    if "fg" in sample:
        masks["fg"] = sample["fg"]
        masks["bg"] = sample["valid"] & ~sample["fg"]
    return masks


class PeakMemory:
    """Peak memory of an evaluation: GPU allocations on CUDA, resident set on the CPU."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.rss_scope = "evaluation" if _reset_rss_peak() else "process"
        self.rss_start = _rss("VmRSS")
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)

    def result(self) -> dict[str, Any]:
        """Bytes; ``rss_scope`` says whether the RSS peak covers this evaluation only or the
        whole process (where the kernel's high-water mark cannot be reset)."""
        out: dict[str, Any] = {
            "peak_rss_bytes": _rss("VmHWM") or _rusage_peak(),
            "start_rss_bytes": self.rss_start,
            "rss_scope": self.rss_scope,
        }
        if self.device.type == "cuda":
            out["peak_cuda_allocated_bytes"] = torch.cuda.max_memory_allocated(self.device)
            out["peak_cuda_reserved_bytes"] = torch.cuda.max_memory_reserved(self.device)
        return out


def _reset_rss_peak() -> bool:
    # Linux resets VmHWM of this process when "5" is written to clear_refs.
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _rss(key: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _rusage_peak() -> int | None:
    if resource is None:  # Windows
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)  # bytes on macOS, KiB else


def infer(
    loaded: LoadedModel, sample: Sample, precision: str = "fp32"
) -> tuple[dict[str, torch.Tensor], float]:
    """Run the model on one sample under `precision`'s autocast (see ``dicc.devices``):
    (outputs, seconds). Bad images become UsageErrors that name the file. The call is the
    model's (:func:`dicc.errors.model_call`): bounded by ``--model-timeout``, and its hang,
    exit or Ctrl-C named with the frame."""
    left = sample["left"][None].to(loaded.device)
    right = sample["right"][None].to(loaded.device)
    # The clock inside the call's guard: the runtime is the model's alone.
    with model_call(f"--model {loaded.spec}", frame_name(sample)):
        synchronize(loaded.device)
        start = time.perf_counter()
        try:
            with torch.inference_mode(), autocast(loaded.device, precision):
                outputs = loaded(left, right)
        except ValueError as err:  # the models' own input checks, written for users
            raise UsageError(f"{sample['meta']['path']}: {err}") from None
        synchronize(loaded.device)
        seconds = time.perf_counter() - start
    return outputs, seconds


def frame_name(sample: Sample) -> str:
    """How messages name the frame a model was on: ``frame 3 (rds.h5::test/3)``, its index
    in the dataset and its path."""
    return f"frame {sample['meta']['index']} ({sample['meta']['path']})"


def kitti_submission(folder: str | Path) -> Sink:
    """A sink writing ``folder/disp_0/<frame>.png`` as the KITTI benchmark expects: uint16
    round(d * 256), at least 1 at every pixel (the prediction is dense)."""
    folder = Path(folder) / "disp_0"

    def write(sample: Sample, pred: np.ndarray, _outputs) -> None:
        dense = np.clip(np.nan_to_num(pred, nan=0.0, posinf=0.0), 0, None)
        write_kitti_png(folder / f"{sample['meta']['frame']}.png", dense, np.ones(pred.shape, bool))

    return write


def figures(folder: str | Path, max_disp: float, capabilities: Capabilities) -> Sink:
    """A sink writing ``<frame>_disp.png`` (scaled to ``max_disp`` px), ``<frame>_error.png``
    (where there is ground truth) and ``<frame>_entropy.png`` (models that return an entropy,
    its scale from :func:`dicc.hub.contract.max_entropy` of the model's ``capabilities``)
    into ``folder``."""
    folder = Path(folder)

    def write(sample: Sample, pred: np.ndarray, outputs) -> None:
        stem = folder / sample["meta"]["frame"]
        atomic_write_bytes(f"{stem}_disp.png", visualize.disparity_png(pred, max_disp))
        if bool(sample["valid"].any()):
            png = visualize.error_png(pred, sample["disp"], sample["valid"])
            atomic_write_bytes(f"{stem}_error.png", png)
        if "entropy" in outputs:
            png = visualize.entropy_png(outputs["entropy"][0], max_entropy(capabilities, outputs))
            atomic_write_bytes(f"{stem}_entropy.png", png)

    return write


# ---------------------------------------------------------------------------- the loop


class EvaluationCancelled(Exception):
    """``evaluate``'s `cancelled` said yes before a frame (a training run's stop signal)."""


def evaluate(
    loaded: LoadedModel,
    dataset: StereoDataset,
    limit: int = 0,
    warmup: int = 1,
    sinks: Sequence[Sink] = (),
    progress: bool = False,
    precision: str = "fp32",
    cancelled: Callable[[], bool] | None = None,
    perturb: Callable[[LoadedModel, Sample], Sample] | None = None,
    frames: Sequence[int] | None = None,
) -> EvalResult:
    """Score ``loaded`` on the first ``limit`` frames of ``dataset`` (0: all), or on the frame
    indices ``frames`` in their order (a shard's part: :mod:`dicc.evaluation.scoring.shards`
    pools the parts); see the module
    docstring for regions, aggregates, runtime and memory. ``perturb`` (an adversarial attack:
    ``dicc.evaluation.robustness.attacks.attack_perturbation``) replaces each scored sample
    before the model sees it; the warm-up calls and the runtime do not include it.

    A model whose range is still open (``resolve_model`` without one) is built at the
    dataset's range rounded up to a multiple of 3, as ``dicc eval`` builds it.

    Training validates through here too, with a model that is already on its device: it
    passes its autocast `precision` and `cancelled`, asked before each frame, which ends the
    evaluation with EvaluationCancelled when it says yes.
    """
    order = range(min(limit or len(dataset), len(dataset))) if frames is None else frames
    if len(order) == 0:
        raise DatasetError(f"{dataset.name}: split {dataset.split!r} holds no frames to evaluate")
    loaded.bind(round_max_disp(dataset.max_disp))
    memory = PeakMemory(loaded.device)
    first = dataset[order[0]]
    for _ in range(warmup):
        infer(loaded, first, precision)
    pooled = {region: PooledMetrics() for region in REGIONS}
    views: list[Reprojection] = []
    rows: list[dict[str, Any]] = []
    steps = tqdm(order, desc=f"eval {loaded.spec}", unit="frame", disable=None) if progress \
        else order
    for index in steps:
        if cancelled is not None and cancelled():
            raise EvaluationCancelled
        sample = first if index == order[0] else dataset[index]
        if perturb is not None:
            # Many model calls (gradient steps): each is bounded inside, not the whole attack.
            with model_call(f"--model {loaded.spec}", f"{frame_name(sample)}, attacking it",
                            timed=False):
                sample = perturb(loaded, sample)
        outputs, seconds = infer(loaded, sample, precision)
        pred = to_numpy(outputs["disp"][0]).astype(np.float32)
        row, view = _score(sample, pred, pooled, dataset.max_disp, seconds)
        rows.append(row)
        views.append(view)
        for sink in sinks:
            sink(sample, pred, outputs)
    return summarize(rows, pooled, views, warmup, loaded.device, memory.result())


def summarize(rows: list[dict[str, Any]], pooled: dict[str, PooledMetrics],
              views: Sequence[Reprojection], warmup: int, device: torch.device | str,
              memory: dict[str, Any]) -> EvalResult:
    """The result of scored frames: their ``rows`` (in order), the ``pooled`` metrics per
    region and each frame's photometric error (``views``); ``tally`` keeps what pools them
    with other parts (:mod:`dicc.evaluation.scoring.shards`)."""
    present = [r for r in REGIONS if any(r in row["metrics"] for row in rows)]
    times = [row["runtime_s"] for row in rows]
    total = NO_PIXELS
    for view in views:  # frame by frame, as a part pooled with others adds them again
        total += view
    return EvalResult(
        per_image=rows,
        per_image_mean={
            r: mean_per_image([row["metrics"][r] for row in rows if r in row["metrics"]])
            for r in present
        },
        pooled={r: pooled[r].result() for r in present},
        photometric={"pooled": total.mean(), "per_image_mean": mean_per_image(
            [row["photometric"] for row in rows], keys=tuple(total.mean()))},
        runtime={
            "mean_s": statistics.fmean(times),
            "median_s": statistics.median(times),
            "frames": len(times),
            "warmup_calls": warmup,
            "device": str(device),
        },
        memory=memory,
        tally={"pooled": {r: pooled[r].state() for r in present},
               "views": [astuple(view) for view in views]},
    )


def _score(
    sample: Sample, pred: np.ndarray, pooled: dict[str, PooledMetrics], max_disp: float,
    seconds: float,
) -> tuple[dict[str, Any], Reprojection]:
    """One frame's row of the results file and its photometric error."""
    meta = sample["meta"]
    metrics, pixels = {}, {}
    for region, mask in region_masks(sample).items():
        before = pooled[region].count
        try:
            metrics[region] = pooled[region].update(pred, sample["disp"], mask, max_disp)
        except ValueError as err:  # a prediction of another size than its ground truth
            raise UsageError(f"{meta['path']}: {err}") from None
        pixels[region] = pooled[region].count - before
    view = reprojection(sample["left"], sample["right"], torch.from_numpy(pred))
    row = {
        "index": meta["index"],
        "frame": meta["frame"],
        "path": meta["path"],
        "size": list(pred.shape),
        "runtime_s": seconds,
        "pixels": pixels,
        "metrics": metrics,
        "photometric": {**view.mean(), "pixels": view.pixels},
    }
    return row, view


# ---------------------------------------------------------------------------- the command


def environment(device: torch.device) -> dict[str, Any]:
    """Versions and machine facts that a result depends on."""
    facts = {
        "dicc_version": __version__,
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
    }
    if device.type == "cuda":
        facts["gpu"] = torch.cuda.get_device_name(device)
    return facts


def run_eval(config: EvalConfig, progress: bool = False) -> EvalResult:
    """Resolve the model and dataset of ``config``, evaluate, write what it asks for; every
    model call (its factory's and its load check's too) bounded by ``model_timeout``."""
    config.validate()
    with model_timeout(config.model_timeout):
        return _run_eval(config, progress)


def _run_eval(config: EvalConfig, progress: bool) -> EvalResult:
    device = pick_device(config.device)
    if config.out:
        check_output(config.out, "--out")
    if config.kitti_submission:
        check_output(Path(config.kitti_submission) / "disp_0", "--kitti-submission", folder=True)
    if config.figures:
        check_output(config.figures, "--figures", folder=True)
    refuse_onto_inputs(
        [*(("--model", p) for p in model_files(config.model)),
         *(("--data", p) for p in data_paths(config.data))],
        files=[("--out", config.out)],
        folders=[("--kitti-submission", config.kitti_submission), ("--figures", config.figures)])
    dataset = open_dataset(config.data, config.split, config.max_disp)
    loaded = resolve_model(
        config.model, config.max_disp, device, config.allow_untrained,
        default_max_disp=round_max_disp(dataset.max_disp), engine=config.engine,
        precision=config.precision,
    )
    if loaded.max_disp < dataset.max_disp:
        print(
            f"dicc eval: note: {loaded.spec} predicts at most {loaded.max_disp} px but "
            f"{dataset.name} scores ground truth up to {dataset.max_disp:g} px; "
            "pass --max-disp to match them",
            file=sys.stderr,
        )
    if isinstance(dataset, RDSDataset):
        # Before the frames are scored: the user may stop a run whose scores mean little.
        scored = dataset.frames_record(config.limit or None)
        where = f"{config.data} ({dataset.split} split)"
        if line := shared_frames_warning(loaded.spec, loaded.checkpoint, scored, where):
            print(f"dicc eval: warning: {line}", file=sys.stderr)
    sinks = []
    if config.kitti_submission:
        sinks.append(kitti_submission(config.kitti_submission))
    if config.figures:
        sinks.append(figures(config.figures, dataset.max_disp, loaded.capabilities))
    shard = None if config.shard is None else parse_shard(config.shard)
    part = None
    if shard is not None:
        part = shard.frames(min(config.limit or len(dataset), len(dataset)))
        if not part:
            raise UsageError(f"--shard {shard}: {dataset.name} has too few frames to give "
                             f"part {shard.index} any; use fewer parts")
    result = evaluate(loaded, dataset, config.limit, config.warmup, sinks, progress,
                      frames=part)
    if line := result.nonfinite_warning(loaded.spec):
        print(f"dicc eval: warning: {line}", file=sys.stderr)
    result.model = {
        "spec": loaded.spec, "name": loaded.name, "source": loaded.source,
        "max_disp": loaded.max_disp, "config": loaded.config, "checkpoint": loaded.checkpoint,
        "engine": loaded.engine, "precision": loaded.precision,  # None: the model as loaded
    }
    result.dataset = {
        "spec": config.data, "name": dataset.name, "split": dataset.split,
        "max_disp": dataset.max_disp, "frames": len(dataset), "evaluated": len(result.per_image),
    }
    result.environment = {**environment(loaded.device), "eval_config": asdict(config)}
    if shard is not None:
        settings = scored_settings(config, UNSCORED)
        settings["model"] = {"config": loaded.config,
                             "checkpoint": (loaded.checkpoint or {}).get("id")}
        settings["dataset"] = {**result.dataset, "evaluated": None}
        write_json(config.out, {**result.to_json(), "shard": manifest("eval", shard, settings),
                                "tally": result.tally})
    elif config.out:
        write_json(config.out, result.to_json())
    return result


# Settings of dicc eval that name where things go or bound a call, not what is scored.
UNSCORED = ("out", "shard", "kitti_submission", "figures", "model_timeout", "device")


def merge_eval(paths: Sequence[str | Path], out: str | None = None) -> EvalResult:
    """The result of the ``dicc eval --shard K/N`` parts at ``paths``, as one machine scoring
    every frame in order gives it (the same numbers to the last bit; runtime over every
    frame, memory the largest part's peak); written to ``out`` when given."""
    if out:
        check_output(out, "--out")
        refuse_onto_inputs([("--merge", path) for path in paths], files=[("--out", out)])
    parts = check_parts("eval", [(Path(path), read_part(path)) for path in paths])
    rows = [row for part in parts for row in part["per_image"]]
    regions = [r for r in REGIONS if any(r in part["tally"]["pooled"] for part in parts)]
    pooled = {r: PooledMetrics.merged([part["tally"]["pooled"][r] for part in parts
                                       if r in part["tally"]["pooled"]]) for r in regions}
    views = [Reprojection(*view) for part in parts for view in part["tally"]["views"]]
    memory = max((part["memory"] for part in parts),
                 key=lambda m: m.get("peak_rss_bytes") or 0)
    first = parts[0]
    result = summarize(rows, pooled, views, first["runtime"]["warmup_calls"],
                       first["runtime"]["device"], memory)
    result.model = first["model"]
    result.dataset = {**first["dataset"], "evaluated": len(rows)}
    facts = {k: v for k, v in first.items() if k not in EvalResult.DOCUMENT_KEYS}
    config = {**first["eval_config"], "shard": None, "out": out}
    result.environment = {**facts, "eval_config": config,
                          "merged_from": [Path(path).name for path in paths]}
    if out:
        write_json(out, result.to_json())
    return result


# ---------------------------------------------------------------------------- the table


def format_table(result: EvalResult) -> str:
    """Aggregated metrics per region (rows) and metric (columns), the photometric error, then
    runtime and memory."""
    if not result.scored:
        return "\n".join(["no ground truth in these frames: no disparity metric",
                          *_footer(result)])
    header = ["region", "agg", "px", *KEYS]
    rows = []
    for region in result.pooled:
        pixels = sum(row["pixels"].get(region, 0) for row in result.per_image)
        for agg, table in (("pooled", result.pooled), ("mean", result.per_image_mean)):
            cells = [f"{table[region][key]:.3f}" for key in KEYS]
            rows.append([region if agg == "pooled" else "", agg, f"{pixels:,}", *cells])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) if i > 1 else c.ljust(w) for i, (c, w) in
                       enumerate(zip(cells, widths, strict=True))).rstrip()
             for cells in [header, *rows]]
    return "\n".join([*lines, *_footer(result)])


def _footer(result: EvalResult) -> list[str]:
    runtime, memory = result.runtime, result.memory
    lines = []
    if result.photometric:
        view = result.photometric["pooled"]
        lines.append(
            f"photometric error (needs no ground truth): {view['l1']:.2f} grey levels "
            f"|left - right warped by the prediction|, SSIM+L1 {view['ssim_l1']:.4f}, over "
            f"{100 * view['in_view']:.1f} % of the pixels (their matches in view)")
    lines += [
        f"runtime: {1e3 * runtime['median_s']:.1f} ms/frame median, "
        f"{1e3 * runtime['mean_s']:.1f} ms mean over {runtime['frames']} frames on "
        f"{runtime['device']} (after {runtime['warmup_calls']} warm-up calls)"
    ]
    parts = []
    if memory.get("peak_cuda_allocated_bytes") is not None:
        parts.append(f"{memory['peak_cuda_allocated_bytes'] / 2**20:.0f} MiB CUDA allocated")
    if memory.get("peak_rss_bytes"):
        parts.append(f"{memory['peak_rss_bytes'] / 2**20:.0f} MiB resident "
                     f"({memory['rss_scope']} peak)")
    lines.append("peak memory: " + (", ".join(parts) or "unknown on this platform"))
    return lines
