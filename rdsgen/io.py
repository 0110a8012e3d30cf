"""The rdsgen HDF5 format: writing (atomic), reading, regenerating and merging shards.

Layout: groups ``train`` and ``test`` hold (N, H, W) datasets ``left``, ``right`` (uint8),
``disp_left``, ``disp_right`` (float32, pixels), ``occ_left``, ``occ_right``, ``hole_left``,
``hole_right`` (bool) and ``frame_seed`` (N,) int64. Train holds frame indices
0..n_train-1, test the rest. Root attributes: ``params`` (RDSParams JSON), ``seed``,
``version``; a shard file also has ``shard`` = "K/N".

One frame per chunk, gzip level 1 (shuffled for float32). Chunks are compressed by the
process that renders the frame and written with direct chunk writes, so compression runs in
parallel and the file does not depend on the number of workers.
"""

from __future__ import annotations

import os
import tempfile
import zlib
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from dicc.errors import UsageError
from rdsgen import __version__
from rdsgen.config import RDSParams
from rdsgen.frame import FRAME_KEYS, generate_frame

GROUPS = ("train", "test")
DTYPES = {"left": np.uint8, "right": np.uint8, "disp_left": np.float32,
          "disp_right": np.float32, "occ_left": np.bool_, "occ_right": np.bool_,
          "hole_left": np.bool_, "hole_right": np.bool_}
# Level 1 compresses dots and (quantised) disparities nearly as well as level 6 at a third
# of the time; compression is the second cost after rendering.
GZIP_LEVEL = 1


def shard_range(n: int, shard: tuple[int, int] | None) -> range:
    """Frame indices of shard (K, N), K in 1..N: the K-th of N near-equal contiguous parts."""
    if shard is None:
        return range(n)
    k, parts = shard
    return range((k - 1) * n // parts, k * n // parts)


def locate(params: RDSParams, index: int) -> tuple[str, int]:
    """(group, position in the group) of global frame `index`."""
    if index < params.n_train:
        return "train", index
    return "test", index - params.n_train


def encode_chunks(frame: dict[str, np.ndarray]) -> dict[str, bytes]:
    """Each array of a frame as the bytes of its compressed HDF5 chunk (shuffle + deflate,
    exactly HDF5's filter pipeline for the datasets made by DatasetWriter)."""
    chunks = {}
    for key in FRAME_KEYS:
        a = np.ascontiguousarray(frame[key], dtype=DTYPES[key])
        if a.itemsize > 1:  # HDF5's shuffle: all first bytes, then all second bytes, ...
            a = np.ascontiguousarray(a.view(np.uint8).reshape(-1, a.itemsize).T)
        chunks[key] = zlib.compress(a.tobytes(), GZIP_LEVEL)
    return chunks


class _AtomicFile:
    """An HDF5 file written under a temporary name in the target folder and renamed onto
    `path` by commit(). Leaving the `with` block without commit() (an exception, Ctrl-C,
    SIGTERM turned into an exception) deletes the temporary file: `path` is never partial."""

    def __init__(self, path: str | Path, force: bool):
        self.path = path = Path(path)
        if path.is_dir():
            raise UsageError(f"{path} is a directory; give a file name with --out")
        if path.exists() and not force:
            raise UsageError(f"{path} exists; pass --force to overwrite it or choose another --out")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        except (FileExistsError, NotADirectoryError) as err:
            raise UsageError(f"cannot write {path}: a part of {path.parent} is a file, not a "
                             "folder; choose another --out") from err
        except OSError as err:
            raise UsageError(f"cannot write {path} ({err.strerror}); choose a writable --out") \
                from err
        os.close(fd)
        self.tmp = Path(tmp)
        self.file: h5py.File | None = None

    def __enter__(self) -> h5py.File:
        try:
            self.file = h5py.File(self.tmp, "w")
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise
        return self.file

    def commit(self) -> int:
        """Close, rename onto the target and return its size in bytes."""
        self.file.close()
        self.file = None
        os.replace(self.tmp, self.path)
        return self.path.stat().st_size

    def __exit__(self, *exc: object) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None
            self.tmp.unlink(missing_ok=True)


def _write_header(f: h5py.File, params: RDSParams, shard: tuple[int, int] | None) -> None:
    f.attrs["params"] = params.to_json()
    f.attrs["seed"] = params.seed
    f.attrs["version"] = __version__
    if shard is not None:
        f.attrs["shard"] = f"{shard[0]}/{shard[1]}"


def _group_slice(params: RDSParams, indices: range, group: str) -> range:
    """Positions within `group` of the frames whose global indices are `indices`."""
    if group == "train":
        return range(min(indices.start, params.n_train), min(indices.stop, params.n_train))
    return range(max(indices.start - params.n_train, 0), max(indices.stop - params.n_train, 0))


class DatasetWriter:
    """Write an rdsgen file (or shard) atomically, one frame at a time:

        with DatasetWriter(path, params) as w:
            for i in range(params.n):
                w.write(i, encode_chunks(frame_i), seed_i)
            size = w.commit()

    Frames must come in increasing index order for the file bytes to be reproducible.
    """

    def __init__(self, path: str | Path, params: RDSParams, shard: tuple[int, int] | None = None,
                 force: bool = False):
        self.params = params
        self.shard = shard
        self.indices = shard_range(params.n, shard)
        self._atomic = _AtomicFile(path, force)
        self._written = 0

    def __enter__(self) -> DatasetWriter:
        f = self._atomic.__enter__()
        try:
            self._create(f)
        except BaseException:
            self._atomic.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._atomic.__exit__()

    def _create(self, f: h5py.File) -> None:
        p = self.params
        _write_header(f, p, self.shard)
        self._groups = {}
        self._seeds = {}
        for group in GROUPS:
            positions = _group_slice(p, self.indices, group)
            g = f.create_group(group)
            for key in FRAME_KEYS:
                dtype = np.dtype(DTYPES[key])
                g.create_dataset(key, shape=(len(positions), p.height, p.width), dtype=dtype,
                                 maxshape=(None, p.height, p.width),
                                 chunks=(1, p.height, p.width), compression="gzip",
                                 compression_opts=GZIP_LEVEL, shuffle=dtype.itemsize > 1,
                                 track_times=False)
            self._groups[group] = (g, positions.start)
            self._seeds[group] = np.zeros(len(positions), np.int64)

    def write(self, index: int, chunks: dict[str, bytes], seed: int) -> None:
        """Store global frame `index` from its encoded chunks (encode_chunks)."""
        group, pos = locate(self.params, index)
        g, first = self._groups[group]
        for key in FRAME_KEYS:
            g[key].id.write_direct_chunk((pos - first, 0, 0), chunks[key])
        self._seeds[group][pos - first] = seed
        self._written += 1

    def commit(self) -> int:
        """Finish and rename onto the target; returns the file size in bytes."""
        if self._written != len(self.indices):
            raise RuntimeError(f"wrote {self._written} of {len(self.indices)} frames")
        for group, (g, _) in self._groups.items():
            g.create_dataset("frame_seed", data=self._seeds[group], track_times=False)
        return self._atomic.commit()


def _open_rds(path: str | Path) -> h5py.File:
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"{path} does not exist; give the path of an rdsgen .h5 file")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise UsageError(f"{path} is not an HDF5 file ({err}); give an rdsgen .h5 file") from err
    if "params" not in f.attrs:
        f.close()
        raise UsageError(f"{path} has no 'params' attribute; it was not written by rdsgen")
    return f


def read_params(path: str | Path) -> RDSParams:
    """The RDSParams an rdsgen file was generated with."""
    with _open_rds(path) as f:
        return RDSParams.from_json(f.attrs["params"])


def read_frame(path: str | Path, split: str, index: int) -> dict[str, np.ndarray]:
    """Stored frame `index` of group `split` ("train" or "test"), FRAME_KEYS -> (H, W)."""
    with _open_rds(path) as f:
        return {key: f[split][key][index] for key in FRAME_KEYS}


def regenerate_frame(path: str | Path, split: str, index: int) -> dict[str, np.ndarray]:
    """Render frame `index` of group `split` again from the file's params and seed alone."""
    with _open_rds(path) as f:
        params = RDSParams.from_json(f.attrs["params"])
        seed = int(f[split]["frame_seed"][index])
    return generate_frame(params, seed)


def _read_shards(paths: Sequence[str | Path]) -> tuple[RDSParams, list[Path]]:
    """Check that `paths` are all N shards of one data set; return its params and the paths
    in shard order."""
    found: dict[int, Path] = {}
    params_json = parts = None
    for path in map(Path, paths):
        with _open_rds(path) as f:
            spec = f.attrs.get("shard")
            if spec is None:
                raise UsageError(f"{path} is not a shard (no 'shard' attribute); "
                                 "merge only files written with --shard")
            k, n = (int(v) for v in str(spec).split("/"))
            if params_json is None:
                params_json, parts = f.attrs["params"], n
            elif f.attrs["params"] != params_json or n != parts:
                raise UsageError(f"{path} belongs to another data set (different params or "
                                 "shard count); merge shards of one run only")
        if k in found:
            raise UsageError(f"shards {found[k]} and {path} are both part {k}/{n}; "
                             "give each part once")
        found[k] = path
    missing = sorted(set(range(1, parts + 1)) - set(found))
    if missing:
        raise UsageError(f"shard part(s) {', '.join(map(str, missing))} of {parts} missing; "
                         "give all parts")
    return RDSParams.from_json(params_json), [found[k] for k in sorted(found)]


def merge_shards(out: str | Path, shard_paths: Sequence[str | Path], copy: bool = False,
                 force: bool = False) -> int:
    """Present the shards of one data set as a single file at `out`; returns its size.

    copy=False: HDF5 virtual datasets that point at the shards (by paths relative to `out`,
    so the folder can move; the shards must stay). copy=True: a self-contained file whose
    chunks are copied without recompression, byte-identical to a one-machine run.
    """
    params, paths = _read_shards(shard_paths)
    if copy:
        with DatasetWriter(out, params, force=force) as writer:
            for k, path in enumerate(paths, start=1):
                _copy_chunks(writer, params, path, shard_range(params.n, (k, len(paths))))
            return writer.commit()
    atomic = _AtomicFile(out, force)
    with atomic as f:
        _write_header(f, params, None)
        for group in GROUPS:
            _link_group(f.create_group(group), group, params, paths, Path(out).parent)
        return atomic.commit()


def _copy_chunks(writer: DatasetWriter, params: RDSParams, path: Path, indices: range) -> None:
    with h5py.File(path, "r") as f:
        for i in indices:
            group, pos = locate(params, i)
            pos -= _group_slice(params, indices, group).start
            chunks = {}
            for key in FRAME_KEYS:
                mask, data = f[group][key].id.read_direct_chunk((pos, 0, 0))
                if mask != 0:
                    raise UsageError(f"{path}: chunk {group}/{key}[{pos}] is stored unfiltered; "
                                     "it was not written by this rdsgen")
                chunks[key] = data
            writer.write(i, chunks, int(f[group]["frame_seed"][pos]))


def _link_group(g: h5py.Group, group: str, params: RDSParams, paths: list[Path],
                folder: Path) -> None:
    """Virtual datasets of `group` stacking the shards' parts in shard order."""
    parts = [(path, len(_group_slice(params, shard_range(params.n, (k, len(paths))), group)))
             for k, path in enumerate(paths, start=1)]
    total = sum(m for _, m in parts)
    shape = (params.height, params.width)
    for key in FRAME_KEYS:
        layout = h5py.VirtualLayout(shape=(total, *shape), dtype=DTYPES[key])
        start = 0
        for path, m in parts:
            if m:
                source = os.path.relpath(path.resolve(), folder.resolve())
                layout[start: start + m] = h5py.VirtualSource(source, f"{group}/{key}",
                                                              shape=(m, *shape))
                start += m
        g.create_virtual_dataset(key, layout, fillvalue=0)
    seeds = []
    for path, _ in parts:
        with h5py.File(path, "r") as f:
            seeds.append(f[group]["frame_seed"][:])
    g.create_dataset("frame_seed", data=np.concatenate(seeds), track_times=False)
