"""Plain stereo pairs without ground truth, for prediction.

``root`` is a folder, searched recursively for left images whose right partner follows one of
the usual naming conventions (:data:`NAMING`), or two explicit paths (a sequence
``(left, right)`` or the string ``"LEFT,RIGHT"``). Samples have ``disp`` zeros and nothing
``valid``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

from dicc.datasets.base import StereoDataset, Transform
from dicc.datasets.errors import DatasetError
from dicc.datasets.io import read_image
from dicc.datasets.sample import Sample, make_sample

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp"}

NAMING = (
    ("left", "right"),
    ("Left", "Right"),
    ("LEFT", "RIGHT"),
    ("im0", "im1"),
    ("img0", "img1"),
    ("L", "R"),
    ("image_2", "image_3"),
    ("image_0", "image_1"),
    ("colored_0", "colored_1"),
    ("cam0", "cam1"),
    ("view1", "view5"),
)
"""(left token, right token): a token is a whole word of the path, delimited by anything but
letters and digits, e.g. ``left/0001.png``, ``scene_left.png``, ``im0.png``, ``a_L.jpg``,
``image_2/000000_10.png``. The last occurrence in the path is replaced."""

_RULES = [(re.compile(rf"(?<![A-Za-z0-9]){re.escape(a)}(?![A-Za-z0-9])"), b) for a, b in NAMING]
LAYOUT = (
    "a folder of pairs named " + ", ".join(f"{a}/{b}" for a, b in NAMING) + ", or LEFT,RIGHT paths"
)


def partner(relative: str) -> list[str]:
    """Candidate right-image paths for a left-image path (posix, relative), best first."""
    candidates = []
    for pattern, replacement in _RULES:
        matches = list(pattern.finditer(relative))
        if matches:
            last = matches[-1]
            candidates.append(relative[: last.start()] + replacement + relative[last.end() :])
    return candidates


def find_pairs(folder: Path) -> list[tuple[Path, Path, str]]:
    """Every (left, right, frame id) below ``folder``, sorted by the left path."""
    files = {
        p.relative_to(folder).as_posix()
        for p in folder.rglob("*")
        if p.suffix.lower() in IMAGE_SUFFIXES
    }
    pairs = []
    for relative in sorted(files):
        right = next((c for c in partner(relative) if c in files), None)
        if right is not None:
            pairs.append(
                (folder / relative, folder / right, Path(relative).with_suffix("").as_posix())
            )
    return pairs


class PairsDataset(StereoDataset):
    """Image pairs for prediction. ``max_disp`` (default 192) is only recorded in ``meta``."""

    name = "pairs"

    def __init__(
        self,
        root: str | os.PathLike | Sequence[str | os.PathLike] | None,
        split: str = "train",
        max_disp: float | None = None,
        transform: Transform | None = None,
    ):
        super().__init__(split, 192.0 if max_disp is None else max_disp, transform)
        if root is None:
            raise DatasetError(f"pairs: no root given; pass {LAYOUT}")
        if isinstance(root, str) and "," in root and not Path(root).exists():
            root = root.split(",")
        if isinstance(root, (str, os.PathLike)):
            folder = Path(root).expanduser()
            if not folder.is_dir():
                raise DatasetError(f"pairs: {folder} is not a folder; pass {LAYOUT}")
            self.pairs = find_pairs(folder)
            if not self.pairs:
                raise DatasetError(f"pairs: no stereo pairs found in {folder}; expected {LAYOUT}")
        else:
            paths = [Path(p).expanduser() for p in root]
            if len(paths) != 2:
                raise DatasetError(f"pairs: expected two paths (left, right), got {len(paths)}")
            for path in paths:
                if not path.is_file():
                    raise DatasetError(f"pairs: missing image {path}")
            self.pairs = [(paths[0], paths[1], paths[0].stem)]

    def __len__(self) -> int:
        return len(self.pairs)

    def load(self, index: int) -> Sample:
        left, right, frame = self.pairs[index]
        return make_sample(read_image(left), read_image(right), None, self.meta(index, left, frame))
