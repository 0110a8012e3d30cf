"""Learning-rate schedules as functions of the step."""

from __future__ import annotations

import pytest

from dicc.train.config import TrainConfig
from dicc.train.schedule import learning_rate


def _lrs(total: int, **changes) -> list[float]:
    cfg = TrainConfig(lr=1.0, **changes)
    return [learning_rate(step, total, cfg) for step in range(total)]


def test_constant_with_linear_warmup():
    assert _lrs(6, warmup=3) == pytest.approx([1 / 3, 2 / 3, 1, 1, 1, 1])


def test_step_multiplies_by_gamma():
    assert _lrs(6, schedule="step", lr_step=2, lr_gamma=0.1) == pytest.approx(
        [1, 1, 0.1, 0.1, 0.01, 0.01])


def test_cosine_runs_from_lr_to_min_lr():
    lrs = _lrs(11, schedule="cosine", min_lr=0.1)
    assert lrs[0] == pytest.approx(1) and lrs[-1] == pytest.approx(0.1)
    assert lrs[5] == pytest.approx(0.55)
    assert all(a > b for a, b in zip(lrs, lrs[1:], strict=False))


def test_onecycle_rises_then_falls():
    lrs = _lrs(10, schedule="onecycle", warmup=4)
    assert lrs[0] == pytest.approx(1 / 25)
    assert max(lrs) == pytest.approx(1) and lrs.index(max(lrs)) == 4
    assert lrs[-1] == pytest.approx(0)
