"""ETH3D two-view stereo (grayscale; replicated to 3 channels like every other dataset).

``root/two_view_training/<scene>/{im0.png,im1.png,calib.txt}`` with the ground truth either
in the same scene folders or in ``root/two_view_training_gt/<scene>/{disp0GT.pfm,
mask0nocc.png}`` (as the archives unpack), and ``root/two_view_test/<scene>/``. A folder
of scene folders (with their ground truth inside) also works as ``root`` for ``train``.
"""

from __future__ import annotations

import os

from dicc.datasets.base import Transform, no_frames, require_dir
from dicc.datasets.scenes import GT_NAMES, Scene, SceneFolderDataset, scene_dirs

PAPER_MAX_DISP = 48.0
LAYOUT = (
    "two_view_training/<scene>/{im0.png,im1.png}, two_view_training_gt/<scene>/"
    "{disp0GT.pfm,mask0nocc.png} and two_view_test/<scene>/"
)


class ETH3DDataset(SceneFolderDataset):
    """ETH3D two-view scenes; ``max_disp`` defaults to the paper's 48 pixels."""

    name = "eth3d"
    layout = LAYOUT

    def __init__(
        self,
        root: str | os.PathLike | None,
        split: str = "train",
        max_disp: float | None = None,
        transform: Transform | None = None,
    ):
        super().__init__(split, PAPER_MAX_DISP if max_disp is None else max_disp, transform)
        self.root = require_dir(root, self.name, LAYOUT)
        folder = self.root / ("two_view_training" if split == "train" else "two_view_test")
        if split == "train" and not scene_dirs(folder):
            folder = self.root
        scenes = []
        for images in scene_dirs(folder):
            gt = None
            if split == "train":
                separate = self.root / "two_view_training_gt" / images.name
                inside = any((images / n).is_file() for n in GT_NAMES)
                gt = images if inside or not separate.is_dir() else separate
            scenes.append(Scene(images=images, ground_truth=gt))
        if not scenes:
            raise no_frames(self.name, self.root, split, LAYOUT)
        self.scenes = scenes
