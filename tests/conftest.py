"""Fixtures shared by every test package."""

from __future__ import annotations

import pytest

# A checkpoint the project could plan but does not ship: every real planned name is shipped,
# so the "not shipped yet" paths are tested with this one.
UNSHIPPED = "dicc-kitti2015"
UNSHIPPED_COMMAND = ("dicc train --model dicc --data kitti2015:/data/kitti --init dicc-photo "
                     "--out runs/dicc-kitti2015")


def plan_unshipped(monkeypatch: pytest.MonkeyPatch) -> str:
    """Register UNSHIPPED as a planned pretrained name for the test; returns it."""
    from dicc.evaluation.models import PRETRAINED

    monkeypatch.setitem(PRETRAINED, UNSHIPPED, UNSHIPPED_COMMAND)
    return UNSHIPPED


@pytest.fixture
def unshipped(monkeypatch) -> str:
    """A planned pretrained name with no shipped weights."""
    return plan_unshipped(monkeypatch)


@pytest.fixture(scope="module")
def unshipped_in_module():
    """The same for module-scoped fixtures: planned for every test of the module."""
    with pytest.MonkeyPatch.context() as patch:
        yield plan_unshipped(patch)
