"""What a training run reports: a JSON-lines metrics log, TensorBoard events, a progress bar.

Only the process that writes (rank 0) opens anything; the others get a log whose methods do
nothing. ``metrics.jsonl`` holds one object per line, each with ``step`` and ``kind``
(``train``, ``val`` or ``event``). On resume, lines past the resumed step (written after the
last checkpoint by the run that stopped) are dropped so the log reads as one run; a new run
in a folder whose run stopped before its first checkpoint starts the log afresh.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from dicc.files import atomic_write
from dicc.hub.checkpoint import jsonable

LOG_NAME = "metrics.jsonl"
TB_DIR = "tensorboard"


def _summary_writer(folder: Path, purge_step: int | None):
    """A TensorBoard SummaryWriter, or (None, reason) when TensorBoard is not installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # optional and slow to import
    except ImportError as err:
        return None, f"TensorBoard events off ({err.name or err} missing: pip install tensorboard)"
    return SummaryWriter(str(folder), purge_step=purge_step), ""


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """The entries of a metrics log (a missing file is an empty log)."""
    path = Path(path)
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class RunLog:
    """Metrics log, TensorBoard and progress bar of one run (no-ops when not `enabled`)."""

    def __init__(
        self,
        out: Path,
        *,
        enabled: bool,
        total: int,
        start: int,
        tensorboard: bool = True,
        progress: bool = True,
    ) -> None:
        self.enabled = enabled
        self.writer = None
        self.bar = None
        self.file = None
        if not enabled:
            return
        path = out / LOG_NAME
        if path.exists():
            # Lines past `start` are a stopped run's, after its last checkpoint; at start 0
            # that is all of them (a run that stopped before its first checkpoint, which
            # this new run replaces), so the log never mixes two runs.
            kept = [e for e in read_log(path) if e.get("step", 0) <= start] if start else []
            text = "".join(json.dumps(e) + "\n" for e in kept)
            atomic_write(path, lambda f: f.write(text.encode()))
        self.file = path.open("a")
        if tensorboard:
            # The same for TensorBoard: events at or past `start` from earlier files are void.
            self.writer, reason = _summary_writer(out / TB_DIR, start)
            if reason:
                self.note(reason)
        if progress:
            self.bar = tqdm(total=total, initial=start, desc="train", unit="step",
                            dynamic_ncols=True, file=sys.stderr)

    def note(self, message: str) -> None:
        """One line for the user, printed without breaking the progress bar."""
        if self.enabled:
            tqdm.write(message, file=sys.stderr)

    def record(self, step: int, kind: str, values: dict[str, Any]) -> None:
        """Append an entry to the metrics log and its numbers to TensorBoard (``kind/key``)."""
        if not self.enabled:
            return
        entry = jsonable({"step": step, "kind": kind, "time": round(time.time(), 3), **values})
        self.file.write(json.dumps(entry) + "\n")
        self.file.flush()
        if self.writer is not None and kind != "event":
            for key, value in values.items():
                if isinstance(value, int | float) and not isinstance(value, bool):
                    self.writer.add_scalar(f"{kind}/{key}", value, step)

    def images(self, step: int, images: dict[str, np.ndarray | torch.Tensor]) -> None:
        """Images for TensorBoard: (H, W) maps in [0, 1] or (3, H, W) images in [0, 1]."""
        if self.writer is None:
            return
        for name, image in images.items():
            image = torch.as_tensor(image).detach().float().cpu().clamp(0, 1)
            self.writer.add_image(f"val/{name}", image, step,
                                  dataformats="HW" if image.ndim == 2 else "CHW")

    def progress(self, step: int, values: dict[str, float]) -> None:
        """Move the bar to `step` and show `values` (loss, EPE, samples/s)."""
        if self.bar is None:
            return
        self.bar.update(step - self.bar.n)
        self.bar.set_postfix({k: f"{v:.3g}" for k, v in values.items()}, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writer is not None:
            self.writer.close()
        if self.file is not None:
            self.file.close()
