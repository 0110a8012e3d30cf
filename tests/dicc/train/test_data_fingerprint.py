"""dicc.train.data.fingerprint: the training data's identity in a checkpoint's sidecar."""

from __future__ import annotations

import h5py

from dicc.datasets import get_dataset
from dicc.train.data import FINGERPRINT_FRAMES, fingerprint


def _recompressed(source, target):
    """The same frames as `source` in other bytes: every dataset gzip-9 instead of rdsgen's
    compression, attributes copied."""
    with h5py.File(source, "r") as old, h5py.File(target, "w") as new:
        def copy(name, obj):
            if isinstance(obj, h5py.Group):
                new.require_group(name).attrs.update(obj.attrs)
            else:
                new.create_dataset(name, data=obj[()], compression="gzip", compression_opts=9,
                                   chunks=obj.chunks).attrs.update(obj.attrs)
        new.attrs.update(old.attrs)
        old.visititems(copy)
    return target


def _fingerprint(path):
    return fingerprint(str(path), get_dataset("rds", path, split="train"))


def test_the_frames_digest_follows_the_frames_not_the_bytes(rds_file, make_rds, tmp_path):
    original = _fingerprint(rds_file)
    same_frames = _fingerprint(_recompressed(rds_file, tmp_path / "gzip.h5"))
    assert same_frames["bytes"] != original["bytes"]
    assert same_frames["sha256_head"] != original["sha256_head"]
    assert same_frames["frames_sha256"] == original["frames_sha256"]
    assert original["frames_hashed"] == min(FINGERPRINT_FRAMES, original["samples"]) > 0
    # Other frames (another seed), same sizes and options otherwise: another digest.
    other = _fingerprint(make_rds(tmp_path / "seed6.h5", seed=6))
    assert other["frames_sha256"] != original["frames_sha256"]
