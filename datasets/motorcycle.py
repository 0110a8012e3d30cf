"""The Middlebury 2014 Motorcycle pair that scikit-image ships: a real sample, no download.

Quarter resolution (500 x 741), inf = unknown disparity; left (y, x) matches right (y, x - d).
"""

from __future__ import annotations

import numpy as np

from dicc.datasets.base import StereoDataset, Transform
from dicc.datasets.errors import DatasetError
from dicc.datasets.sample import Sample, make_sample

QUARTER_MAX_DISP = 216.0  # the paper's Middlebury setting (432 at half) at quarter resolution


class MotorcycleDataset(StereoDataset):
    """One sample: ``skimage.data.stereo_motorcycle()``. ``root`` must be None."""

    name = "motorcycle"

    def __init__(
        self,
        root: None = None,
        split: str = "train",
        max_disp: float | None = None,
        transform: Transform | None = None,
    ):
        if root is not None:
            raise DatasetError(
                f"motorcycle: takes no root (got {root}); it ships with scikit-image"
            )
        super().__init__(split, QUARTER_MAX_DISP if max_disp is None else max_disp, transform)
        self._arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return 1

    def load(self, index: int) -> Sample:
        if self._arrays is None:
            # scikit-image's data module is slow to import: only when the pair is read
            from skimage import data

            try:
                self._arrays = data.stereo_motorcycle()
            except Exception as err:  # pooch/network failures come in many types
                raise DatasetError(
                    f"motorcycle: scikit-image could not provide the pair ({err})"
                ) from None
        left, right, disp = self._arrays
        meta = self.meta(index, "skimage.data.stereo_motorcycle", "Motorcycle")
        return make_sample(
            left.astype(np.float32) / 255.0, right.astype(np.float32) / 255.0, disp, meta
        )
