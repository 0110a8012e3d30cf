"""Generate a data set (or one shard of it) into an HDF5 file, in parallel processes.

Frame i is rendered from frame_seed(seed, i) alone and compressed by the process that
renders it; the main process writes chunks in index order, so the file is byte-identical
for any number of workers.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from rdsgen.config import RDSParams
from rdsgen.frame import frame_seed, generate_frame
from rdsgen.io import DatasetWriter, encode_chunks, shard_range


@dataclass(frozen=True)
class Summary:
    """What a run wrote: path, frames, wall seconds and file size in bytes."""

    path: Path
    frames: int
    seconds: float
    bytes: int

    def line(self) -> str:
        rate = self.frames / self.seconds if self.seconds > 0 else float("inf")
        return (f"wrote {self.path}: {self.frames} frames in {self.seconds:.1f} s, "
                f"{rate:.1f} frames/s, {self.bytes} bytes ({self.bytes / 2**20:.1f} MiB)")


class Stopped(BaseException):
    """A signal (SIGINT or SIGTERM) asked the run to stop; the temporary file is removed."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


_worker_params: RDSParams | None = None


def _init_worker(params: RDSParams) -> None:
    # The parent alone handles Ctrl-C and SIGTERM, and ends the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    global _worker_params
    _worker_params = params


def encoded_frame(params: RDSParams, index: int) -> tuple[int, int, dict[str, bytes]]:
    """(index, frame seed, compressed chunks) of global frame `index`."""
    seed = frame_seed(params.seed, index)
    return index, seed, encode_chunks(generate_frame(params, seed))


def _encoded_in_worker(index: int) -> tuple[int, int, dict[str, bytes]]:
    return encoded_frame(_worker_params, index)


def _frames(params: RDSParams, indices: range, workers: int
            ) -> Iterator[tuple[int, int, dict[str, bytes]]]:
    if workers == 1:
        for i in indices:
            yield encoded_frame(params, i)
        return
    with multiprocessing.get_context().Pool(workers, _init_worker, (params,)) as pool:
        yield from pool.imap(_encoded_in_worker, indices, chunksize=4)


def write_dataset(params: RDSParams, out: str | Path, *, workers: int = 1,
                  shard: tuple[int, int] | None = None, force: bool = False,
                  progress: bool = False,
                  stop_signal: Callable[[], int | None] = lambda: None) -> Summary:
    """Render the frames of `shard` (all frames if None) into `out`, atomically.

    `stop_signal` is polled after every frame: a signal number it returns ends the run with
    Stopped. A signal handler that raises can lose its exception when the signal lands in a
    weakref callback or a finalizer (Python then only prints it), so the poll is what makes
    Ctrl-C reliable.
    """
    start = time.perf_counter()
    indices = shard_range(params.n, shard)
    with DatasetWriter(out, params, shard=shard, force=force) as writer:
        bar = tqdm(total=len(indices), unit="frame", disable=not progress, dynamic_ncols=True)
        with bar:
            for index, seed, chunks in _frames(params, indices, workers):
                writer.write(index, chunks, seed)
                bar.update()
                if (signum := stop_signal()) is not None:
                    raise Stopped(signum)
        size = writer.commit()
    return Summary(Path(out), len(indices), time.perf_counter() - start, size)
