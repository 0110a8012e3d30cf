"""Scene-folder datasets (Middlebury 2014, ETH3D two-view): one folder per stereo pair.

A scene folder holds ``im0.png`` (left), ``im1.png`` (right), ``calib.txt`` and, with ground
truth, ``disp0GT.pfm`` (inf = unknown) and ``mask0nocc.png`` (255 = non-occluded). The ground
truth may also sit in a parallel folder (ETH3D ships it as ``two_view_training_gt``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dicc.datasets.base import StereoDataset
from dicc.datasets.errors import DatasetError
from dicc.datasets.io import read_disparity_pfm, read_image, read_mask
from dicc.datasets.sample import Sample, make_sample

GT_NAMES = ("disp0GT.pfm", "disp0.pfm")
NOC_VALUE = 255


@dataclass(frozen=True)
class Scene:
    images: Path
    ground_truth: Path | None  # folder holding disp0GT.pfm / mask0nocc.png; None for test


def scene_dirs(folder: Path) -> list[Path]:
    """The sub-folders of ``folder`` that hold an ``im0.png``, sorted by name."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if (p / "im0.png").is_file())


def read_calib(path: Path) -> dict[str, str]:
    """``calib.txt`` as a dict of its ``key=value`` lines ({} when the file is absent)."""
    if not path.is_file():
        return {}
    entries = {}
    for line in path.read_text(errors="replace").splitlines():
        key, sep, value = line.partition("=")
        if sep:
            entries[key.strip()] = value.strip()
    return entries


def calib_ndisp(scene: Path) -> int | None:
    """The ``ndisp`` bound of a scene's calib.txt (pixels at that folder's resolution)."""
    value = read_calib(scene / "calib.txt").get("ndisp")
    try:
        return int(float(value)) if value is not None else None
    except ValueError:
        raise DatasetError(f"{scene / 'calib.txt'}: ndisp={value!r} is not a number") from None


def downsample(array: np.ndarray, scale: float, nearest: bool) -> np.ndarray:
    """Resize (H, W[, C]) by ``scale`` < 1: area-averaged images, nearest for GT and masks.

    Nearest sampling keeps inf (unknown) and never blends disparities across object edges.
    """
    height, width = array.shape[:2]
    size = (max(1, int(width * scale + 0.5)), max(1, int(height * scale + 0.5)))
    return cv2.resize(array, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


class SceneFolderDataset(StereoDataset):
    """Shared loader; subclasses fill ``self.scenes`` and may set ``self.scale`` < 1."""

    scenes: list[Scene]
    scale: float = 1.0
    layout: str = ""  # the expected folder layout, for error messages

    def __len__(self) -> int:
        return len(self.scenes)

    def load(self, index: int) -> Sample:
        scene = self.scenes[index]
        left = read_image(scene.images / "im0.png")
        right = read_image(scene.images / "im1.png")
        meta = self.meta(index, scene.images / "im0.png", scene.images.name)
        disp = noc = None
        if scene.ground_truth is not None:
            gt_file = next(
                (scene.ground_truth / n for n in GT_NAMES if (scene.ground_truth / n).is_file()),
                None,
            )
            if gt_file is None:
                raise DatasetError(
                    f"{self.name}: missing ground truth {scene.ground_truth / GT_NAMES[0]}; "
                    f"expected {self.layout}"
                )
            disp = read_disparity_pfm(gt_file)
            mask_file = scene.ground_truth / "mask0nocc.png"
            noc = read_mask(mask_file) == NOC_VALUE if mask_file.is_file() else None
        if self.scale != 1.0:
            left, right = downsample(left, self.scale, False), downsample(right, self.scale, False)
            if disp is not None:
                disp = downsample(disp, self.scale, True) * self.scale
            if noc is not None:
                noc = downsample(noc.astype(np.uint8), self.scale, True).astype(bool)
        return make_sample(left, right, disp, meta, non_occluded=noc)
