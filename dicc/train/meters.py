"""Running measures of the training steps: wall time per phase and means of logged values."""

from __future__ import annotations

import time

import torch

from dicc.devices import synchronize


class Timer:
    """Wall time per phase of the training steps (data, forward, backward, update); time
    between :meth:`pause` and the next :meth:`start` (evaluation, saving) is not counted.

    With `profile`, each phase boundary waits for the GPU so that the shares are true; without
    it the phases see only the host's side, which costs nothing, and a step's total is still
    right because each step ends by reading its loss.
    """

    def __init__(self, device: torch.device, profile: bool = False, before: float = 0.0) -> None:
        self.device = device
        self.profile = profile
        self.before = before  # seconds of training steps in earlier sessions of the run
        self.totals: dict[str, float] = {}
        self.phase: str | None = None
        self.since = 0.0
        self.steps = 0

    def start(self, phase: str) -> None:
        """End the current phase (if any) and start `phase`."""
        self.pause()
        self.phase, self.since = phase, self._now()

    def pause(self) -> None:
        """End the current phase; the time until the next :meth:`start` is not counted."""
        if self.phase is not None:
            self.totals[self.phase] = self.totals.get(self.phase, 0.0) + self._now() - self.since
        self.phase = None

    def _now(self) -> float:
        if self.profile:
            synchronize(self.device)  # phases end when the GPU is done
        return time.perf_counter()

    def seconds(self) -> float:
        """Seconds of training steps over all sessions of the run."""
        return self.before + sum(self.totals.values())

    def samples_per_s(self, samples_per_step: int) -> float:
        """Throughput of this session's training steps."""
        seconds = sum(self.totals.values())
        return self.steps * samples_per_step / seconds if seconds > 0 else 0.0

    def shares(self) -> dict[str, float]:
        """Fraction of this session's step time per phase."""
        seconds = sum(self.totals.values()) or 1.0
        return {k: v / seconds for k, v in self.totals.items()}


class Window:
    """Running means of the logged values since the last log line."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.count = 0

    def add(self, **values: float) -> None:
        """Add one step's values."""
        for key, value in values.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
        self.count += 1

    def mean(self) -> dict[str, float]:
        """The means since the last call, which starts a new window."""
        out = {k: v / max(1, self.count) for k, v in self.sums.items()}
        self.sums, self.count = {}, 0
        return out
