"""Learning rate as a pure function of the step, so that a resumed run needs no scheduler state."""

from __future__ import annotations

import math

from dicc.train.config import TrainConfig

ONECYCLE_START = 1 / 25  # onecycle starts at lr / 25, as torch's OneCycleLR does
ONECYCLE_WARMUP = 0.3  # fraction of the run spent rising when `warmup` is 0


def learning_rate(step: int, total: int, cfg: TrainConfig) -> float:
    """The learning rate of optimizer update `step` (0-based) of a `total`-step run."""
    if cfg.schedule == "onecycle":
        rise = cfg.warmup or max(1, round(ONECYCLE_WARMUP * total))
        if step < rise:
            start = cfg.lr * ONECYCLE_START
            return start + (cfg.lr - start) * step / rise
        return _cosine(step - rise, total - rise, cfg.lr, cfg.min_lr)
    warm = min(1.0, (step + 1) / cfg.warmup) if cfg.warmup else 1.0
    if cfg.schedule == "constant":
        return cfg.lr * warm
    if cfg.schedule == "step":
        return cfg.lr * warm * cfg.lr_gamma ** (step // cfg.lr_step)
    if cfg.schedule == "cosine":
        if step < cfg.warmup:
            return cfg.lr * warm
        return _cosine(step - cfg.warmup, total - cfg.warmup, cfg.lr, cfg.min_lr)
    raise ValueError(f"unknown schedule {cfg.schedule!r}")


def _cosine(step: int, length: int, high: float, low: float) -> float:
    t = min(1.0, step / max(1, length - 1))
    return low + (high - low) * 0.5 * (1 + math.cos(math.pi * t))
