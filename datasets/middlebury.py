"""Middlebury 2014 (MiddEval3) at full, half or quarter resolution.

``root`` is the ``MiddEval3`` folder (or its parent) with ``trainingF|H|Q/<scene>/`` and
``testF|H|Q/<scene>/``, or a folder of full-resolution scene folders (the 2014 "perfect"
downloads, ``disp0.pfm``). When the requested resolution is missing, a higher one is
downsampled: images by area averaging, disparity by nearest sampling and scaled with the
image, so that it stays in pixels of the returned resolution.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from dicc.datasets.base import Transform, require_dir
from dicc.datasets.errors import DatasetError
from dicc.datasets.scenes import Scene, SceneFolderDataset, calib_ndisp, scene_dirs

RESOLUTIONS = {"full": ("F", 1.0), "half": ("H", 0.5), "quarter": ("Q", 0.25)}
PAPER_MAX_DISP_HALF = 432.0  # the paper's setting at half resolution; scaled with the image
LAYOUT = (
    "MiddEval3/trainingF|H|Q/<scene>/{im0.png,im1.png,disp0GT.pfm,mask0nocc.png,calib.txt} "
    "and testF|H|Q/<scene>/"
)


class Middlebury2014Dataset(SceneFolderDataset):
    """Middlebury 2014 scenes; ``resolution`` is ``"full"``, ``"half"`` (default) or ``"quarter"``.

    ``max_disp`` defaults to 432 at half resolution (864 full, 216 quarter). ``ndisp[i]`` is
    scene i's calib.txt bound, in pixels of the returned resolution.
    """

    name = "middlebury2014"
    layout = LAYOUT

    def __init__(
        self,
        root: str | os.PathLike | None,
        split: str = "train",
        max_disp: float | None = None,
        transform: Transform | None = None,
        resolution: str = "half",
    ):
        if resolution not in RESOLUTIONS:
            raise DatasetError(
                f"middlebury2014: unknown resolution {resolution!r}; choose full, half or quarter"
            )
        letter, target = RESOLUTIONS[resolution]
        default = PAPER_MAX_DISP_HALF * target / 0.5
        super().__init__(split, default if max_disp is None else max_disp, transform)
        self.root = require_dir(root, self.name, LAYOUT)
        self.resolution = resolution
        folder, source = self._find_folder(letter, target)
        self.scale = target / source
        gt = split == "train"
        self.scenes = [Scene(images=d, ground_truth=d if gt else None) for d in scene_dirs(folder)]
        bounds = [calib_ndisp(s.images) for s in self.scenes]
        self.ndisp = [None if b is None else math.ceil(b * self.scale) for b in bounds]

    def _find_folder(self, letter: str, target: float) -> tuple[Path, float]:
        """The folder to read and its resolution, preferring the requested one."""
        base = self.root / "MiddEval3" if (self.root / "MiddEval3").is_dir() else self.root
        prefix = "training" if self.split == "train" else "test"
        available = []
        for candidate, (cand_letter, cand_scale) in sorted(
            RESOLUTIONS.items(), key=lambda kv: kv[1][1]
        ):
            folder = base / f"{prefix}{cand_letter}"
            if cand_scale >= target and scene_dirs(folder):
                return folder, cand_scale
            if scene_dirs(folder):
                available.append(candidate)
        if self.split == "train" and scene_dirs(base):
            return base, 1.0  # a plain folder of full-resolution scenes
        have = (
            f" (found only {', '.join(available)}, which cannot be upsampled)" if available else ""
        )
        raise DatasetError(
            f"middlebury2014: no {self.split} scenes at {letter} resolution or above under "
            f"{base}{have}; expected {LAYOUT}"
        )
