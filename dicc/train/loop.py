"""The training loop behind ``dicc train``: Adam on the paper's loss, with evaluation,
checkpoints, resume, data-parallel processes and mixed precision.

A run folder holds ``config.toml`` (the resolved config), ``metrics.jsonl``, ``tensorboard/``,
the checkpoints ``last`` and ``best`` (see :mod:`dicc.hub.checkpoint`) and ``last.state.pt``, the
state that ``--resume`` continues from. ``last`` is saved at every evaluation (or every
``save_interval`` steps), at the end, and on SIGINT/SIGTERM; ``best`` whenever the validation
``best_metric`` improves. In deterministic mode a resumed run reaches bit-identical weights to
an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from dicc.devices import autocast
from dicc.errors import UsageError
from dicc.evaluation.metrics import KEYS as METRIC_KEYS
from dicc.evaluation.metrics import PooledMetrics
from dicc.files import atomic_write
from dicc.hub import checkpoint
from dicc.models.registry import build_model, model_options
from dicc.models.stereo import round_max_disp
from dicc.train import distributed
from dicc.train.config import CONFIG_NAME, TrainConfig, to_toml
from dicc.train.data import (
    batches_per_epoch,
    check_crop,
    fingerprint,
    open_datasets,
    train_loader,
)
from dicc.train.loss import disparity_loss, masked_epe, supervised_mask
from dicc.train.run_log import RunLog
from dicc.train.schedule import learning_rate

STATE_NAME = "last" + checkpoint.STATE_SUFFIX


class TrainingDiverged(RuntimeError):
    """The loss or the weights became NaN/inf; the last good checkpoint is left in place."""


@dataclass
class TrainResult:
    """How a run ended: ``status`` is ``done`` or ``stopped`` (by stop_after, time_limit, or
    the signal number in ``signal``), with a resumable checkpoint either way."""

    out: Path
    status: str
    step: int
    total_steps: int
    metrics: dict[str, float] = field(default_factory=dict)
    best: dict[str, Any] = field(default_factory=dict)
    samples_per_s: float = 0.0
    profile: dict[str, float] = field(default_factory=dict)
    signal: int | None = None


def train(cfg: TrainConfig) -> TrainResult:
    """Run (or resume, when ``cfg.resume`` names a run folder) one training run."""
    cfg.validate()
    ctx = distributed.setup(cfg.device)
    try:
        with _machine(cfg, ctx.device), _StopSignals() as stop:
            return _Run(cfg, ctx, stop).run()
    finally:
        ctx.close()


# ---------------------------------------------------------------------------- process state


@contextlib.contextmanager
def _machine(cfg: TrainConfig, device: torch.device):
    """Threads, determinism and cuDNN settings for the run, restored afterwards."""
    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    cudnn = (torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.deterministic:
        # warn_only: a few CUDA kernels (bilinear upsampling backward) have no deterministic
        # version; on the CPU every op of our models is deterministic.
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
    elif device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed crop size: autotuning pays off
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic, warn_only=warn_only)
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = cudnn


class _StopSignals:
    """SIGINT/SIGTERM ask the loop to save and stop; a second signal aborts at once."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, _frame) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *_exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def _rng_state() -> dict[str, Any]:
    # Only torch's generators: augmentation draws from generators seeded per sample and
    # epoch, and nothing in the models uses Python's or numpy's global ones.
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ---------------------------------------------------------------------------- evaluation


class EvaluationCancelled(Exception):
    """A stop signal arrived while the validation split was being scored."""


@torch.no_grad()
def evaluate(
    model: nn.Module, dataset, frames: int, device: torch.device, precision: str = "fp32",
    cancelled: Callable[[], bool] = lambda: False,
) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
    """Pooled metrics (see ``dicc.evaluation.metrics``) over the first `frames` frames of
    `dataset` (0: all), one full frame at a time, and images of the first frame for display:
    ``left`` (3, H, W), ``disparity``, ``error`` (0 to 4 px), ``entropy``, each (H, W) in [0, 1].
    ``cancelled`` is asked before each frame; EvaluationCancelled when it says yes.
    """
    was_training = model.training
    model.eval()
    pooled = PooledMetrics()
    images: dict[str, torch.Tensor] = {}
    try:
        for index in range(min(frames or len(dataset), len(dataset))):
            if cancelled():
                raise EvaluationCancelled
            sample = dataset[index]
            left = sample["left"][None].to(device)
            right = sample["right"][None].to(device)
            with autocast(device, precision):
                outputs = model(left, right)
            pred = outputs["disp"][0].float().cpu()
            pooled.update(pred, sample["disp"], sample["valid"], dataset.max_disp)
            if index == 0:
                images = _display(sample, pred, outputs, dataset.max_disp)
    finally:
        model.train(was_training)
    return pooled.result(), images


def _display(sample, pred: torch.Tensor, outputs, max_disp: float) -> dict[str, torch.Tensor]:
    error = (pred - sample["disp"]).abs().clamp(max=4) / 4 * sample["valid"]
    images = {"left": sample["left"], "disparity": pred / max_disp, "error": error}
    if "entropy" in outputs:
        entropy = outputs["entropy"][0].float().cpu()
        images["entropy"] = entropy / entropy.max().clamp(min=1e-6)
    return images


# ---------------------------------------------------------------------------- the run


class _Run:
    def __init__(self, cfg: TrainConfig, ctx: distributed.Context, stop: _StopSignals) -> None:
        if cfg.resume:
            cfg = dataclasses.replace(cfg, out=cfg.resume)
        # Refuse an unknown model or metric, or fp16 on the CPU, before any work.
        model_options(cfg.model)
        if cfg.best_metric not in METRIC_KEYS:
            raise UsageError(f"best_metric {cfg.best_metric!r} is not one of {METRIC_KEYS}")
        autocast(ctx.device, cfg.precision)
        self.train_set, self.val_set = open_datasets(cfg)
        if not cfg.max_disp:
            # The data's own range, rounded up to what the cost volumes need.
            max_disp = round_max_disp(self.train_set.max_disp)
            cfg = dataclasses.replace(cfg, max_disp=max_disp)
        self.cfg, self.ctx, self.stop = cfg, ctx, stop
        self.out = Path(cfg.out)
        resume_state = self._prepare_folder()
        self.per_epoch = batches_per_epoch(self.train_set, cfg.batch_size, ctx.world)
        check_crop(self.train_set, cfg.crop)
        self.total = cfg.steps or cfg.epochs * self.per_epoch
        self.dataset_id = fingerprint(cfg.data, self.train_set)

        self.model = self._build_model()
        self.optimizer = torch.optim.Adam(
            [p for p in self.model.parameters() if p.requires_grad],
            lr=cfg.lr, betas=(cfg.beta1, cfg.beta2), weight_decay=cfg.weight_decay,
        )
        self.scaler = torch.amp.GradScaler(ctx.device.type, enabled=cfg.precision == "fp16")
        self.step = 0
        self.best: dict[str, Any] = {}
        self.last_saved: int | None = None
        self.metrics: dict[str, float] = {}
        self.timer = _Timer(ctx.device)
        self.seconds_before = 0.0
        if resume_state is not None:
            self._restore(resume_state)
        self.net = self.model
        if ctx.distributed:
            ids = [ctx.device.index] if ctx.device.type == "cuda" else None
            self.net = DistributedDataParallel(self.model, device_ids=ids)

    # ------------------------------------------------------------------ setup

    def _prepare_folder(self) -> dict[str, Any] | None:
        """Check the run folder, write the resolved config; the resume state if resuming."""
        state_path = self.out / STATE_NAME
        if self.cfg.resume:
            state = checkpoint.load_state(state_path)
            saved = state.get("config", {})
            for key in ("model", "model_options", "max_disp"):
                if key in saved and saved[key] != self.cfg.to_dict()[key]:
                    raise UsageError(
                        f"--resume {self.out}: the run was trained with {key}={saved[key]!r}, "
                        f"not {self.cfg.to_dict()[key]!r}; start a new run with --init instead"
                    )
        else:
            state = None
            if state_path.exists() or (self.out / "last.safetensors").exists():
                raise UsageError(
                    f"{self.out} already holds a run; continue it with --resume {self.out}, "
                    "or pass another --out"
                )
        if self.ctx.is_main:
            atomic_write(self.out / CONFIG_NAME,
                                    lambda f: f.write(to_toml(self.cfg).encode()))
        return state

    def _build_model(self) -> nn.Module:
        # The same seed on every rank gives every rank the same initial weights.
        torch.manual_seed(self.cfg.seed)
        try:
            model = build_model(self.cfg.model, max_disp=self.cfg.max_disp,
                                **self.cfg.model_options)
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, UsageError):
                raise
            raise UsageError(f"cannot build model {self.cfg.model!r}: {err}") from None
        if not any(p.requires_grad for p in model.parameters()):
            raise UsageError(
                f"model {self.cfg.model!r} has no learnable parameters, so there is nothing to "
                "train; evaluate it directly (dicc eval)"
            )
        if self.cfg.init and not self.cfg.resume:
            note = checkpoint.init_from(model, self.cfg.init, self.cfg.init_strict)
            if self.ctx.is_main:
                print(note)
        return model.to(self.ctx.device).train()

    def _restore(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        _set_rng_state(state["rng"])
        self.step = int(state["step"])
        self.best = dict(state.get("best", {}))
        self.last_saved = self.step
        self.seconds_before = float(state.get("train_seconds", 0.0))
        if state.get("world", 1) != self.ctx.world and self.ctx.is_main:
            print(f"note: the run had {state.get('world', 1)} process(es), now {self.ctx.world}: "
                  "batches differ from those of an uninterrupted run from here on")

    # ------------------------------------------------------------------ saving

    def _sidecar(self) -> dict[str, Any]:
        return {"config": self.cfg.to_dict(), "dataset": self.dataset_id, "step": self.step,
                "metrics": self.metrics}

    def _write(self, save, *args, **kwargs) -> None:
        try:
            save(*args, **kwargs)
        except ValueError as err:  # non-finite weights: keep the good checkpoint
            raise TrainingDiverged(f"{err}; {self._last_good()}") from None

    def _save(self) -> None:
        """Rank 0 writes ``last`` and the resume state; every rank waits for it."""
        if self.ctx.is_main:
            self._write(checkpoint.save_checkpoint, self.model, self.out / "last",
                        **self._sidecar())
            checkpoint.save_state(self.out / STATE_NAME, {
                "step": self.step,
                "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else {},
                "rng": _rng_state(),
                "best": self.best,
                "config": self.cfg.to_dict(),
                "world": self.ctx.world,
                "train_seconds": self._train_seconds(),
            })
        self.last_saved = self.step
        self.ctx.barrier()

    def _last_good(self) -> str:
        if self.last_saved is None:
            return "no checkpoint had been saved yet"
        return f"the last good checkpoint is {self.out / 'last'} (step {self.last_saved})"

    # ------------------------------------------------------------------ evaluation

    def _evaluate(self) -> None:
        """Rank 0 scores the validation split and writes ``best`` when it improved."""
        if self.val_set is None:
            return
        if self.ctx.is_main:
            try:
                metrics, images = evaluate(self.model, self.val_set, self.cfg.eval_frames,
                                           self.ctx.device, self.cfg.precision,
                                           cancelled=lambda: self.stop.signal is not None)
            except EvaluationCancelled:
                # A whole validation pass can take minutes; the signal means "save and stop".
                self.log.note(f"step {self.step}: validation skipped, a stop was requested")
                self.ctx.barrier()
                return
            self.metrics = metrics
            self.log.record(self.step, "val", {**metrics, "train_s": self._train_seconds()})
            self.log.images(self.step, images)
            self.log.note(f"step {self.step}: val " + ", ".join(
                f"{k} {metrics[k]:.3f}" for k in ("epe", "bad_1", "bad_3") if k in metrics))
            value = metrics.get(self.cfg.best_metric, math.nan)
            if math.isfinite(value) and value < self.best.get("value", math.inf):
                self.best = {"metric": self.cfg.best_metric, "value": value, "step": self.step}
                self._write(checkpoint.save_checkpoint, self.model, self.out / "best",
                            **self._sidecar())
        self.ctx.barrier()

    # ------------------------------------------------------------------ the loop

    def run(self) -> TrainResult:
        cfg = self.cfg
        if self.ctx.is_main:
            self._intro()
        self.log = RunLog(self.out, enabled=self.ctx.is_main, total=self.total,
                          start=self.step, tensorboard=cfg.tensorboard, progress=cfg.progress)
        window = _Window()
        started_here = self.step
        self.deadline = time.monotonic() + cfg.time_limit * 60 if cfg.time_limit else math.inf
        status = "done"
        try:
            while self.step < self.total and status == "done":
                epoch, skip = divmod(self.step, self.per_epoch)
                batches = train_loader(self.train_set, cfg, self.ctx.rank, self.ctx.world,
                                       epoch, skip)
                self.timer.start("data")
                for batch in batches:
                    stopping = self._train_step(batch, window)
                    if self.step % cfg.log_interval == 0 or self.step == self.total:
                        self._log_train(window, epoch)
                    if self.step == self.total:
                        break
                    if cfg.eval_interval and self.step % cfg.eval_interval == 0:
                        self._evaluate()
                    if self._save_due():
                        self._save()
                    session_done = cfg.stop_after and self.step - started_here >= cfg.stop_after
                    if stopping or session_done:
                        status = "stopped"
                        break
                    self.timer.start("data")
            if status == "done":
                self._evaluate()
            self._sync_buffers()
            self._save()
        finally:
            self.log.close()
        result = TrainResult(self.out, status, self.step, self.total, self.metrics, self.best,
                             self.timer.samples_per_s(cfg.batch_size * self.ctx.world),
                             self.timer.shares() if cfg.profile else {}, self.stop.signal)
        if self.ctx.is_main:
            self._outro(result)
        return result

    def _train_step(self, batch, window: _Window) -> bool:
        """One update; returns whether the ranks agreed to stop after it (a signal or the
        time limit on any rank)."""
        cfg, device = self.cfg, self.ctx.device
        self.timer.start("forward")
        left, right = batch["left"].to(device), batch["right"].to(device)
        gt, valid = batch["disp"].to(device), batch["valid"].to(device)
        lr = learning_rate(self.step, self.total, cfg)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        with autocast(device, cfg.precision):
            outputs = self.net(left, right)
        loss, parts = disparity_loss(outputs, gt, valid, cfg.max_disp, cfg.coarse_weight,
                                     cfg.refine_weight, cfg.smooth_l1_beta)
        epe = masked_epe(outputs["disp"], gt, supervised_mask(gt, valid, cfg.max_disp))
        # One collective decides for all ranks: a NaN anywhere or a signal anywhere stops all.
        stop_wanted = self.stop.signal is not None or time.monotonic() > self.deadline
        bad, stop, loss_sum, epe_sum = self.ctx.agree([
            float(not math.isfinite(parts["loss"])), float(stop_wanted),
            parts["loss"], 0.0 if math.isnan(epe) else epe,
        ])
        if bad:
            value = parts["loss"] if not math.isfinite(parts["loss"]) else "nan on another rank"
            raise TrainingDiverged(
                f"the loss became {value} at step {self.step} (lr {lr:.3g}): training "
                f"stopped; {self._last_good()}. Lower lr, add warmup or grad_clip, or use fp32"
            )
        self.timer.start("backward")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.timer.start("update")
        if cfg.grad_clip:
            self.scaler.unscale_(self.optimizer)
            nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.timer.pause()
        self.timer.steps += 1
        self.step += 1
        world = self.ctx.world
        window.add(loss=loss_sum / world, epe=epe_sum / world, lr=lr,
                   **{k: v for k, v in parts.items() if k.startswith("loss_")})
        return bool(stop)

    def _save_due(self) -> bool:
        interval = self.cfg.save_interval or self.cfg.eval_interval
        return bool(interval) and self.step % interval == 0

    def _sync_buffers(self) -> None:
        # DDP keeps parameters equal; batch-norm statistics are each rank's own until copied
        # from rank 0, whose model is the one saved.
        if self.ctx.distributed:
            for buffer in self.model.buffers():
                torch.distributed.broadcast(buffer, 0)

    def _train_seconds(self) -> float:
        """Time spent in training steps over all sessions of the run (no evaluation, saving)."""
        return self.seconds_before + sum(self.timer.totals.values())

    def _log_train(self, window: _Window, epoch: int) -> None:
        values = window.mean()
        values["samples_per_s"] = self.timer.samples_per_s(self.cfg.batch_size * self.ctx.world)
        values["epoch"] = epoch
        values["train_s"] = self._train_seconds()
        self.log.record(self.step, "train", values)
        self.log.progress(self.step, {"loss": values["loss"], "epe": values["epe"],
                                      "samples/s": values["samples_per_s"]})

    def _intro(self) -> None:
        what = "resuming" if self.cfg.resume else "training"
        parts = sum(p.numel() for p in self.model.parameters())
        print(
            f"{what} {self.cfg.model} ({parts / 1e6:.2f}M parameters, max_disp "
            f"{self.cfg.max_disp}) on {self.cfg.data} "
            f"({len(self.train_set)} samples, {self.per_epoch} batches/epoch) for "
            f"{self.total} steps from step {self.step}; {self.ctx.world} process(es) on "
            f"{self.ctx.device}, {self.cfg.precision}; run folder {self.out}"
        )

    def _outro(self, result: TrainResult) -> None:
        if result.status == "stopped":
            print(f"stopped at step {result.step}/{result.total_steps}; checkpoint "
                  f"{self.out / 'last'}; continue with: dicc train --resume {self.out}")
        else:
            print(f"done: {result.step} steps in {self._train_seconds() / 60:.1f} min of "
                  f"training steps; last checkpoint {self.out / 'last'}")
        if result.metrics:
            print("final val: " + ", ".join(
                f"{k} {result.metrics[k]:.3f}" for k in ("epe", "bad_1", "bad_2", "bad_3", "d1")))
        if result.best:
            print(f"best val {result.best['metric']} {result.best['value']:.4f} at step "
                  f"{result.best['step']}: {self.out / 'best'}")
        print(f"{result.samples_per_s:.2f} samples/s over the training steps of this session")
        if result.profile:
            print("profile: " + ", ".join(f"{k} {v:.0%}" for k, v in result.profile.items()))


class _Window:
    """Running means of the logged values since the last log line."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.count = 0

    def add(self, **values: float) -> None:
        for key, value in values.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
        self.count += 1

    def mean(self) -> dict[str, float]:
        out = {k: v / max(1, self.count) for k, v in self.sums.items()}
        self.sums, self.count = {}, 0
        return out


class _Timer:
    """Wall time per phase of the training steps (data, forward, backward, update); time
    between :meth:`pause` and the next :meth:`start` (evaluation, saving) is not counted."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.totals: dict[str, float] = {}
        self.phase: str | None = None
        self.since = 0.0
        self.steps = 0

    def start(self, phase: str) -> None:
        self.pause()
        self.phase, self.since = phase, self._now()

    def pause(self) -> None:
        if self.phase is not None:
            self.totals[self.phase] = self.totals.get(self.phase, 0.0) + self._now() - self.since
        self.phase = None

    def _now(self) -> float:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)  # phases end when the GPU is done
        return time.perf_counter()

    def samples_per_s(self, samples_per_step: int) -> float:
        seconds = sum(self.totals.values())
        return self.steps * samples_per_step / seconds if seconds > 0 else 0.0

    def shares(self) -> dict[str, float]:
        seconds = sum(self.totals.values()) or 1.0
        return {k: v / seconds for k, v in self.totals.items()}
