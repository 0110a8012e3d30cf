"""The matching suite's figures, without pytest: the right view of each condition, bad-3 on
the scored pixels with its interval over frames, and the mean change of the disparity.

:mod:`dicc.evaluation.suites.matching_suite` judges its properties on them, and
``dicc report``'s verdict (:mod:`dicc.evaluation.report.verdict`) sets them in its table;
pytest is a development dependency, so what a report needs lives here.
"""

from __future__ import annotations

import numpy as np

from dicc.evaluation.scoring import metrics, statistics
from dicc.evaluation.suites.suite_frames import Frame

CONDITIONS = ("paired", "anticorrelated", "uncorrelated")


def right_view(frame: Frame, condition: str) -> np.ndarray:
    """The right view of ``frame`` under ``condition`` (one of :data:`CONDITIONS`): as
    rendered, contrast-reversed (255 - right), or the right view of another frame."""
    if condition == "anticorrelated":
        return 255 - frame.right
    return frame.unrelated if condition == "uncorrelated" else frame.right


def condition_pairs(frames: list[Frame]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(left, right) uint8 pairs of every frame under each condition, condition by
    condition (:func:`by_condition` splits the disparities back)."""
    return [(f.left, right_view(f, c)) for c in CONDITIONS for f in frames]


def by_condition(disps: list[np.ndarray], frames: int) -> dict[str, list[np.ndarray]]:
    """The (H, W) disparities of :func:`condition_pairs`' pairs by condition."""
    return {c: disps[i * frames:(i + 1) * frames] for i, c in enumerate(CONDITIONS)}


def frame_bad3(disps: list[np.ndarray], frames: list[Frame]
               ) -> tuple[list[float], list[int], int]:
    """Per frame the bad-3 (percent) of ``disps`` over its scored pixels and their count,
    and the number of scored pixels with a NaN or infinite output (counted as wrong)."""
    # The project's one scoring rule (metrics: scored pixels, a non-finite prediction wrong).
    scores = [metrics.compute(d, f.disp, f.scored) for d, f in zip(disps, frames, strict=True)]
    pixels = [int(metrics.scored_mask(f.disp, f.scored).sum()) for f in frames]
    return [s["bad_3"] for s in scores], pixels, sum(s[metrics.NONFINITE] for s in scores)


def bad3(disps: list[np.ndarray], frames: list[Frame]) -> tuple[statistics.Interval, int]:
    """Pooled bad-3 (percent) of ``disps`` over the scored pixels of ``frames``, with its
    interval over frames, and the number of scored pixels with a NaN or infinite output."""
    values, pixels, nonfinite = frame_bad3(disps, frames)
    return statistics.pooled_interval(values, pixels), nonfinite


def mean_change(a: list[np.ndarray], b: list[np.ndarray]) -> statistics.Interval:
    """Mean over frames of each frame's mean |a - b| (px, over pixels where both are finite;
    a frame with none counts as NaN and is dropped), with its interval."""
    per_frame = []
    for x, y in zip(a, b, strict=True):
        both = np.isfinite(x) & np.isfinite(y)
        per_frame.append(float(np.abs(x - y)[both].mean()) if both.any() else np.nan)
    return statistics.mean_interval(per_frame)
