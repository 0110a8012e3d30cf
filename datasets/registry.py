"""One entry point over every dataset: ``get_dataset(name, root=..., split=...)``."""

from __future__ import annotations

import inspect
import os
from pathlib import Path

from dicc.datasets.base import StereoDataset, Transform
from dicc.datasets.errors import DatasetError
from dicc.datasets.eth3d import ETH3DDataset
from dicc.datasets.kitti import KITTI2012Dataset, KITTI2015Dataset
from dicc.datasets.middlebury import Middlebury2014Dataset
from dicc.datasets.motorcycle import MotorcycleDataset
from dicc.datasets.pairs import PairsDataset
from dicc.datasets.rds import RDSDataset
from dicc.datasets.sceneflow import SceneFlowDataset

DATASETS: dict[str, type[StereoDataset]] = {
    cls.name: cls
    for cls in (
        RDSDataset,
        SceneFlowDataset,
        KITTI2012Dataset,
        KITTI2015Dataset,
        Middlebury2014Dataset,
        ETH3DDataset,
        MotorcycleDataset,
        PairsDataset,
    )
}
_COMMON = ("root", "split", "max_disp", "transform")


def list_datasets() -> list[str]:
    """The names :func:`get_dataset` accepts."""
    return list(DATASETS)


def _lookup(name: str) -> type[StereoDataset]:
    try:
        return DATASETS[name.lower()]
    except KeyError:
        raise DatasetError(
            f"unknown dataset {name!r}; choose one of {', '.join(DATASETS)}"
        ) from None


def get_dataset(
    name: str,
    root: str | os.PathLike | None = None,
    split: str = "train",
    max_disp: float | None = None,
    transform: Transform | None = None,
    **options,
) -> StereoDataset:
    """Build dataset ``name`` reading ``root`` (a folder; the .h5 file for ``rds``; nothing
    for ``motorcycle``). ``max_disp`` (pixels) defaults per dataset: the RDS file's own, 192
    for SceneFlow and KITTI, 48 for ETH3D, 432 at half resolution for Middlebury.
    ``options`` go to the dataset (e.g. ``image_pass="final"``, ``resolution="quarter"``).
    """
    cls = _lookup(name)
    accepted = [p for p in inspect.signature(cls).parameters if p not in _COMMON]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        allowed = ", ".join(accepted) or "none"
        raise DatasetError(
            f"{cls.name}: unknown options {', '.join(unknown)} (accepted: {allowed})"
        )
    if root is None and cls is RDSDataset:
        root = "rds.h5"
    return cls(root, split=split, max_disp=max_disp, transform=transform, **options)


def parse_dataset_spec(spec: str) -> tuple[str, str | None]:
    """``"kitti2015:/data/kitti"`` -> ``("kitti2015", "/data/kitti")``; ``"motorcycle"`` ->
    ``("motorcycle", None)``; a plain path ending in ``.h5`` -> ``("rds", path)``.
    """
    name, sep, root = spec.partition(":")
    if name.lower() in DATASETS:
        return name.lower(), (root or None) if sep else None
    if Path(spec).suffix.lower() in (".h5", ".hdf5"):
        return "rds", spec
    raise DatasetError(
        f"unknown dataset spec {spec!r}; use NAME or NAME:ROOT with NAME one of "
        f"{', '.join(DATASETS)}, or a path to an rdsgen .h5 file"
    )
