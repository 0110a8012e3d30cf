"""What a training run sets up before its first step and holds until its end: the process's
torch settings, the stop signals, the locked run folder, the model and the resume state.

The model is a registry name or a user's ``package.module:factory[?k=v...]`` (any torch
``nn.Module`` with the contract of :mod:`dicc.hub.contract`): the steps then update the
network behind its adapter (padding, output conventions: a list of iterations becomes
``disp_sequence``, which the loss supervises), and checkpoints name the factory
(:class:`dicc.hub.checkpoint.Factory`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import torch
from torch import nn

from dicc.errors import UsageError
from dicc.files import atomic_write, take_lock
from dicc.hub import checkpoint
from dicc.hub.resolve import LoadedModel, resolve_model, wrap_model
from dicc.hub.sources import is_factory_spec
from dicc.models.layers import conv3d_channels_last
from dicc.models.registry import build_model
from dicc.train.config import CONFIG_NAME, TrainConfig, to_toml
from dicc.train.run_log import LOG_NAME

STATE_NAME = "last" + checkpoint.STATE_SUFFIX
LOCK_NAME = ".lock"
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class TrainingDiverged(RuntimeError):
    """The loss or the weights became NaN/inf; the last good checkpoint is left in place."""


class WorkerLost(RuntimeError):
    """A DataLoader worker process died (killed by the out-of-memory killer, say); the run
    saved ``last`` at the step it had reached, so ``--resume`` continues it."""


class PeerLost(WorkerLost):
    """A collective of a data-parallel run failed because another of its processes is gone
    (its node died or was killed); ``--resume`` on every node continues from ``last``."""


# torch's SIGCHLD handler (torch.utils.data._utils.signal_handling), told by its module.
_TORCH_SIGCHLD = "torch.utils.data._utils.signal_handling"


# ---------------------------------------------------------------------------- process state


@contextlib.contextmanager
def machine(cfg: TrainConfig, device: torch.device) -> Iterator[None]:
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


class StopSignals:
    """SIGINT/SIGTERM ask the loop to save and stop (a signal before the first step: after
    it); a second signal aborts at once without saving, at start-up too, where the run then
    has no checkpoint and the same command starts it again (README, "Resume")."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, _frame) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *_exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def defer_worker_deaths(self) -> None:
        """Replace torch's SIGCHLD handler (installed by a DataLoader's first iterator) by the
        default until the session ends. torch's raises "DataLoader worker ... is killed by
        signal" from wherever the main process is when a worker dies, in the middle of an
        optimizer step or a checkpoint write as well; without it the loader reports the death
        at its next batch (within 5 s), between two steps, where the run can save."""
        if threading.current_thread() is not threading.main_thread():
            return
        current = signal.getsignal(signal.SIGCHLD)
        if getattr(current, "__module__", None) == _TORCH_SIGCHLD:
            self._previous.setdefault(signal.SIGCHLD, current)
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)


def worker_death(err: RuntimeError, loader_iter: object) -> str | None:
    """What a DataLoader's RuntimeError says of a worker that died ("worker 1234 was killed
    by signal 9 (SIGKILL)"), or None when `err` is another error."""
    text = str(err)
    if not text.startswith("DataLoader worker") or "exited unexpectedly" not in text:
        return None
    dead = [w for w in getattr(loader_iter, "_workers", []) if getattr(w, "exitcode", None)]
    if not dead:
        return text
    code = dead[0].exitcode
    if code < 0:
        try:
            how = f"was killed by signal {-code} ({signal.Signals(-code).name})"
        except ValueError:  # a number this Python has no name for
            how = f"was killed by signal {-code}"
    else:
        how = f"exited with code {code}"
    return f"DataLoader worker (pid {dead[0].pid}) {how}"


@contextlib.contextmanager
def stop_signals_blocked() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back while DataLoader workers are forked.

    A signal to the whole process group (Ctrl-C, ``kill -TERM -PGID``) would otherwise kill a
    worker born in the window before :func:`worker_ignores_stop_signals` ran, and the loader
    would then fail the run. Children inherit the blocked mask; the main process receives
    what arrived meanwhile as soon as the mask is restored.
    """
    if not hasattr(signal, "pthread_sigmask"):  # Windows: no fork, no process groups
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def worker_ignores_stop_signals(_worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: only the main process decides to stop (and saves a
    checkpoint first), so workers ignore the signals a process group receives."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        # Forked with the signals blocked (see stop_signals_blocked); pending ones are dropped.
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


def rng_state() -> dict[str, Any]:
    """torch's generators only: augmentation draws from generators seeded per sample and
    epoch, and nothing in the models uses Python's or numpy's global ones."""
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Put back what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ---------------------------------------------------------------------------- the run folder


def lock_folder(out: Path) -> IO[bytes]:
    """Create `out` and take the advisory lock ``out/.lock`` for this process (the project's
    one lock, :func:`dicc.files.take_lock`); the open lock file is returned, and closing it
    (or the process ending) releases the lock. The file stays: it marks a run folder."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"cannot write {out}: {err.strerror}; choose a writable folder") from None
    fd = take_lock(out / LOCK_NAME,
                   f"{out} is in use by another dicc train; wait for it to end or pass another "
                   "--out",
                   lambda err: f"cannot write {out}: {err.strerror}; choose a writable folder")
    return os.fdopen(fd, "r+b")


def checkpoints_in(out: Path) -> list[str]:
    """Names of the checkpoint files in `out` that a new run would replace."""
    suffixes = (checkpoint.WEIGHTS_SUFFIX, checkpoint.SIDECAR_SUFFIX)
    names = [f"{stem}{suffix}" for stem in ("last", "best") for suffix in suffixes]
    return [name for name in [*names, STATE_NAME] if (out / name).exists()]


def prepare_folder(cfg: TrainConfig, is_main: bool) -> dict[str, Any] | None:
    """Check the run folder `cfg.out` (locked by the caller) and write the resolved config
    there; the resume state when resuming."""
    out = Path(cfg.out)
    if cfg.resume:
        if not (out / STATE_NAME).exists() and (out / LOG_NAME).exists():
            raise UsageError(
                f"--resume {out}: its run stopped before its first checkpoint, so there is "
                f"nothing to resume; run the same dicc train command with --out {out} again "
                "(a new run replaces the stopped one)"
            )
        state = checkpoint.load_state(out / STATE_NAME)
        saved, wanted = state.get("config", {}), cfg.to_dict()
        for key in ("model", "model_options", "max_disp"):
            if key in saved and saved[key] != wanted[key]:
                raise UsageError(
                    f"--resume {out}: the run was trained with {key}={saved[key]!r}, "
                    f"not {wanted[key]!r}; start a new run with --init instead"
                )
    else:
        state = None
        found = checkpoints_in(out)
        if found:
            raise UsageError(
                f"{out} already holds a run; continue it with --resume {out}, or pass "
                f"another --out (found {', '.join(found)})"
            )
    if is_main:
        atomic_write(out / CONFIG_NAME, lambda f: f.write(to_toml(cfg).encode()))
    return state


@dataclass(frozen=True)
class RunModel:
    """The model of a run. ``module``: what the steps update (a registry model itself, a
    user's network behind its adapter); ``loaded``: it as every tool calls it (validation);
    ``factory``: how its checkpoints name a user's network (None: a registry model, whose
    checkpoints name it by its registry name)."""

    module: nn.Module
    loaded: LoadedModel
    factory: checkpoint.Factory | None = None

    @property
    def network(self) -> nn.Module:
        """The network whose weights a checkpoint holds (without the adapter's wrapping)."""
        return self.loaded.model


def new_model(cfg: TrainConfig, device: torch.device, is_main: bool) -> RunModel:
    """The model of `cfg` in training mode on `device`, from `cfg.init`'s weights if given."""
    # The same seed on every rank gives every rank the same initial weights.
    torch.manual_seed(cfg.seed)
    if is_factory_spec(cfg.model):
        loaded = resolve_model(cfg.model, cfg.max_disp, device)
        if not loaded.is_torch:
            raise UsageError(f"--model {cfg.model} gave a {type(loaded.model).__name__}: dicc "
                             "train trains a torch.nn.Module (its parameters)")
        run = RunModel(loaded.built.adapter, loaded,
                       checkpoint.Factory(cfg.model, loaded.max_disp))
    else:
        try:
            model = build_model(cfg.model, max_disp=cfg.max_disp, **cfg.model_options)
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, UsageError):
                raise
            raise UsageError(f"cannot build model {cfg.model!r}: {err}") from None
        run = RunModel(model, wrap_model(model, cfg.model, "training", device))
    if not any(p.requires_grad for p in run.module.parameters()):
        raise UsageError(
            f"model {cfg.model!r} has no learnable parameters, so there is nothing to "
            "train; evaluate it directly (dicc eval)"
        )
    min_size = run.loaded.capabilities.min_size
    if min(cfg.crop) < min_size:
        raise UsageError(
            f"crop {cfg.crop[0]}x{cfg.crop[1]} is too small for {cfg.model}, whose inputs "
            f"must be at least {min_size}x{min_size}: pass --crop H W with H and "
            f"W >= {min_size}"
        )
    if cfg.init and not cfg.resume:
        note = checkpoint.init_from(run.network, cfg.init, cfg.init_strict, run.factory)
        if is_main:
            print(note)
    run.module.to(device).train()
    if device.type == "cpu" and run.factory is None:
        # A registry network's 3D convolutions, faster so on the CPU (not a user's: its
        # code may view its weights as contiguous).
        conv3d_channels_last(run.module)
    return run
