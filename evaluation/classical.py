"""OpenCV's semi-global matching, the classical anchor of the paper's comparisons.

It takes and returns the same things as the project's networks (``(B, 3, H, W)`` tensors in
[0, 1] in, a dict with ``disp`` ``(B, H, W)`` in pixels out), so every tool that evaluates or
benchmarks a network treats it the same way.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
import torch


@dataclass(frozen=True)
class SGBMConfig:
    """StereoSGBM parameters; the defaults follow OpenCV's documented recommendations.

    ``max_disp`` is rounded up to OpenCV's multiple of 16. P1 and P2 are the usual
    8 * channels * block^2 and 32 * channels * block^2 smoothness penalties on grey images.
    """

    max_disp: int = 192
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1
    mode: str = "sgbm_3way"
    # Invalidated pixels (left-right check, uniqueness, speckles) are filled from their row
    # neighbours, taking the farther (smaller) disparity, so that density is 100 % as for
    # the networks; set False to score them as they come (with disparity 0).
    fill_invalid: bool = True


_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh": cv2.STEREO_SGBM_MODE_HH,
}


class SGBM:
    """Callable like a network: ``SGBM(config)(left, right)["disp"]``."""

    name = "sgbm"

    def __init__(self, config: SGBMConfig | None = None) -> None:
        self.config = config or SGBMConfig()
        if self.config.mode not in _MODES:
            raise ValueError(f"unknown SGBM mode {self.config.mode!r}: use one of {list(_MODES)}")
        block = self.config.block_size
        self._matcher = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=16 * -(-self.config.max_disp // 16),
            blockSize=block,
            P1=8 * block * block,
            P2=32 * block * block,
            disp12MaxDiff=self.config.disp12_max_diff,
            uniquenessRatio=self.config.uniqueness_ratio,
            speckleWindowSize=self.config.speckle_window,
            speckleRange=self.config.speckle_range,
            mode=_MODES[self.config.mode],
        )

    def config_dict(self) -> dict:
        return {"name": self.name, **asdict(self.config)}

    def __call__(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, C, H, W) in [0, 1] -> {"disp": (B, H, W)} float32 pixels."""
        pairs = zip(left, right, strict=True)
        disps = [self.match(_grey_u8(lft), _grey_u8(rgt)) for lft, rgt in pairs]
        disp = torch.from_numpy(np.stack(disps))
        return {"disp": disp, "disp_coarse": disp}

    def match(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Grey uint8 (H, W) pair -> float32 (H, W) disparity in pixels."""
        raw = self._matcher.compute(left, right).astype(np.float32) / 16.0
        invalid = raw < 0
        if self.config.fill_invalid:
            return fill_from_row_neighbours(raw, invalid)
        raw[invalid] = 0.0
        return raw


def fill_from_row_neighbours(disp: np.ndarray, invalid: np.ndarray) -> np.ndarray:
    """Replace invalid pixels by the smaller of the nearest valid values left and right."""
    width = disp.shape[1]
    columns = np.arange(width)
    # Index of the nearest valid pixel to the left (and, flipped, to the right) of each pixel.
    left_idx = np.maximum.accumulate(np.where(invalid, -1, columns), axis=1)
    right_idx = np.flip(
        np.minimum.accumulate(np.flip(np.where(invalid, width, columns), axis=1), axis=1), axis=1
    )
    rows = np.arange(disp.shape[0])[:, None]
    from_left = np.where(left_idx >= 0, disp[rows, np.clip(left_idx, 0, width - 1)], np.inf)
    from_right = np.where(right_idx < width, disp[rows, np.clip(right_idx, 0, width - 1)], np.inf)
    filled = np.minimum(from_left, from_right)
    filled[~np.isfinite(filled)] = 0.0  # a row with no valid pixel at all
    return np.where(invalid, filled, disp).astype(np.float32)


def _grey_u8(image: torch.Tensor) -> np.ndarray:
    array = image.detach().float().cpu().clamp(0, 1).numpy()
    grey = array.mean(axis=0) if array.shape[0] != 3 else (
        0.299 * array[0] + 0.587 * array[1] + 0.114 * array[2]
    )
    return np.round(grey * 255).astype(np.uint8)
