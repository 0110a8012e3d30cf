"""Displacement-invariance suite: property tests of a stereo network's cost computation.

Run on the project's models (``pytest -m invariance`` in this repository) or on your own:

    pytest --pyargs dicc.evaluation.invariance_suite -m invariance --stereo-model pkg.mod:make

``make()`` returns a torch module with

- ``features(image) -> (B, C, h, w)``: image (B, 3, H, W) in [0, 1]; the suite uses H = 48
  and W a multiple of 96, and reads the feature stride as W / w;
- ``matching_cost(feat_left, feat_right, shifts) -> (B, len(shifts), h, w)``: one cost slice
  per integer shift, in the given order, slice i comparing left (y, x) with right
  (y, x - shifts[i]);
- optionally ``matching_mode`` (``parallel`` / ``chunked``) and ``chunk_size`` attributes.

Properties (each a hypothesis test; the model is in eval mode, float32):

- ``permutation``: permuting the shifts permutes the cost slices the same way.
- ``chunked``: chunked matching equals parallel matching for every chunk size.
- ``locality``: the slice of shift s depends only on the left features and the right features
  shifted by s: changing right features that shift s never sees leaves it unchanged.
- ``shift``: shifting the right image by ``stride * k`` pixels moves the cost volume by k
  slices. Compared only away from the image borders: columns whose cost reads (through the
  model's receptive field, measured with a gradient probe) pixels that enter or leave the image
  with the shift are excluded.

Tolerance: two costs agree when |a - b| <= 1e-6 + 1e-4 * max|cost|. A known violation
(Baseline3D, whose 3D convolutions mix neighbouring shifts, in the project's default run) must
exceed 100 times that tolerance: the negative control that shows the tests can fail.
"""

from __future__ import annotations

import functools
import math

import pytest
import torch
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

HEIGHT = 48  # image rows everywhere in the suite
SMALL_WIDTH = 96  # image columns for the properties that need no border exclusion
REL_TOL, ABS_TOL = 1e-4, 1e-6
VIOLATION_FACTOR = 100

SUITE_SETTINGS = settings(
    max_examples=6,
    deadline=None,
    derandomize=True,
    database=None,
    # No shrinking: the first failing example is reported as found, so that a failing model
    # (and the negative control) costs no more than a passing one.
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=[HealthCheck.too_slow],
)

seeds = st.integers(0, 2**31 - 1)


def _images(seed: int, count: int, width: int, batch: int = 1) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return [torch.rand(batch, 3, HEIGHT, width, generator=generator) for _ in range(count)]


def _tolerance(reference: torch.Tensor) -> float:
    return ABS_TOL + REL_TOL * reference.abs().max().item()


def _check(agrees: bool, expected: bool, prop: str, detail: str) -> None:
    """Assert that property ``prop`` holds, or for a negative control that it is violated."""
    if expected:
        assert agrees, f"{prop} property violated: {detail}"
    else:
        assert not agrees, f"negative control: {prop} was expected to be violated, but {detail}"


def _compare(a: torch.Tensor, b: torch.Tensor, expected: bool) -> tuple[bool, str]:
    """(agreement, description); for a negative control agreement means within 100x tol."""
    tol = _tolerance(a)
    diff = (a - b).abs().max().item()
    limit = tol if expected else VIOLATION_FACTOR * tol
    return diff <= limit, f"max difference {diff:.3g} (tolerance {tol:.3g})"


def _require_api(model) -> None:
    needed = ("features", "matching_cost")
    missing = [name for name in needed if not callable(getattr(model, name, None))]
    if missing:
        pytest.fail(
            f"{type(model).__name__} lacks {', '.join(missing)}(): the suite needs a "
            "cost-volume model exposing features() and matching_cost()"
        )


@functools.cache
def _feature_stride(model) -> int:
    (image,) = _images(0, 1, SMALL_WIDTH)
    with torch.no_grad():
        width = model.features(image).shape[-1]
    if SMALL_WIDTH % width:
        pytest.fail(f"features() of a {SMALL_WIDTH}-pixel-wide image is {width} wide: no stride")
    return SMALL_WIDTH // width


@functools.cache
def _right_radius(model, block: int = 32) -> int | None:
    """How many feature cells to either side of the compared right cell a cost cell reads,
    measured as the extent of d cost / d right image for a block of ``block`` columns (which
    covers every alignment of a stride-2 pyramid up to 32) of the slice of shift 0, computed
    among shifts 0..3 (a model may couple slices). None: wider than the probe."""
    stride = _feature_stride(model)
    for cells in (512, 1024):
        width = stride * cells
        left, right = _images(1, 2, width)
        right.requires_grad_(True)
        with torch.enable_grad():
            feat_left = model.features(left).detach()
            cost = model.matching_cost(feat_left, model.features(right), range(4))
            first = cells // 2 - block // 2
            (grad,) = torch.autograd.grad(
                cost[:, 0, :, first : first + block].sum(), right, allow_unused=True
            )
        touched = torch.zeros(0) if grad is None else grad.abs().sum(dim=(0, 1, 2)).nonzero()
        if touched.numel() == 0:
            pytest.fail("the cost of shift 0 does not depend on the right image at all")
        lo, hi = touched.min().item(), touched.max().item()
        if lo > 0 and hi < width - 1:
            reach = max((first + block) * stride - lo, hi + 1 - first * stride)
            return math.ceil(reach / stride) + 2
    return None


@pytest.mark.invariance
@SUITE_SETTINGS
@given(
    shifts=st.lists(st.integers(-8, 16), min_size=2, max_size=6, unique=True),
    data=st.data(),
    seed=seeds,
)
def test_permuting_shifts_permutes_cost_slices(stereo_case, shifts, data, seed):
    model = stereo_case.model
    _require_api(model)
    order = data.draw(st.permutations(range(len(shifts))), label="order")
    assume(list(order) != sorted(order))
    left, right = _images(seed, 2, SMALL_WIDTH, batch=2)
    with torch.no_grad():
        feat_left, feat_right = model.features(left), model.features(right)
        cost = model.matching_cost(feat_left, feat_right, shifts)
        permuted = model.matching_cost(feat_left, feat_right, [shifts[i] for i in order])
    expected = stereo_case.expects("permutation")
    agrees, detail = _compare(cost[:, list(order)], permuted, expected)
    _check(agrees, expected, "permutation", f"shifts {shifts} reordered {list(order)}: {detail}")


@pytest.mark.invariance
@SUITE_SETTINGS
@given(
    shifts=st.lists(st.integers(-6, 12), min_size=1, max_size=7, unique=True),
    chunk_size=st.integers(1, 8),
    seed=seeds,
)
def test_chunked_matching_equals_parallel(stereo_case, shifts, chunk_size, seed):
    model = stereo_case.model
    _require_api(model)
    if not hasattr(model, "matching_mode"):
        pytest.skip(f"{stereo_case.id} has no matching_mode: nothing to compare")
    left, right = _images(seed, 2, SMALL_WIDTH)
    mode, size = model.matching_mode, model.chunk_size
    try:
        with torch.no_grad():
            feat_left, feat_right = model.features(left), model.features(right)
            model.matching_mode = "parallel"
            parallel = model.matching_cost(feat_left, feat_right, shifts)
            model.matching_mode, model.chunk_size = "chunked", chunk_size
            chunked = model.matching_cost(feat_left, feat_right, shifts)
    finally:
        model.matching_mode, model.chunk_size = mode, size
    expected = stereo_case.expects("chunked")
    agrees, detail = _compare(parallel, chunked, expected)
    _check(agrees, expected, "chunked", f"shifts {shifts}, chunk_size {chunk_size}: {detail}")


@pytest.mark.invariance
@SUITE_SETTINGS
@given(
    shift=st.integers(-6, 8).filter(bool),
    others=st.lists(st.integers(-8, 10), max_size=3, unique=True),
    data=st.data(),
    seed=seeds,
)
def test_cost_slice_depends_only_on_its_shift(stereo_case, shift, others, data, seed):
    model = stereo_case.model
    _require_api(model)
    # Shift s compares right column x - s with left column x: a positive s never sees the
    # last s right columns, a negative s never the first -s. The witness shift sees part of
    # that band, so the perturbation is visible to the model.
    witness = shift - 1 if shift > 0 else shift + 1
    shifts = list(dict.fromkeys([shift, witness, *others]))
    shifts = data.draw(st.permutations(shifts), label="shifts")
    left, right = _images(seed, 2, SMALL_WIDTH)
    with torch.no_grad():
        feat_left, feat_right = model.features(left), model.features(right)
        width = feat_right.shape[-1]
        unseen = slice(width - shift, width) if shift > 0 else slice(0, -shift)
        changed = feat_right.clone()
        generator = torch.Generator().manual_seed(seed)
        noise = torch.randn(changed[..., unseen].shape, generator=generator)
        changed[..., unseen] += (1 + feat_right.std()) * noise
        cost = model.matching_cost(feat_left, feat_right, shifts)
        cost_changed = model.matching_cost(feat_left, changed, shifts)
    i, j = shifts.index(shift), shifts.index(witness)
    visible, _ = _compare(cost[:, j], cost_changed[:, j], expected=True)
    assert not visible, (
        f"changing right features in columns {unseen.start}..{unseen.stop - 1} did not change "
        f"the slice of shift {witness}, which compares them: the model ignores its features"
    )
    expected = stereo_case.expects("locality")
    agrees, detail = _compare(cost[:, i], cost_changed[:, i], expected)
    _check(
        agrees,
        expected,
        "locality",
        f"slice of shift {shift} (shifts {shifts}) after changing right columns "
        f"{unseen.start}..{unseen.stop - 1} it never sees: {detail}",
    )


@pytest.mark.invariance
@settings(SUITE_SETTINGS, max_examples=3)
@given(
    k=st.integers(1, 4),
    first=st.integers(0, 3),
    count=st.integers(1, 4),
    seed=seeds,
)
def test_shifting_right_image_moves_cost_volume(stereo_case, k, first, count, seed):
    model = stereo_case.model
    _require_api(model)
    stride = _feature_stride(model)
    radius = _right_radius(model)
    if radius is None:
        pytest.skip(f"{stereo_case.id}: receptive field wider than the probe, no interior")
    moved_shifts = list(range(first, first + count))
    cells = k + moved_shifts[-1] + 2 * radius + 16  # 16 interior columns at least
    width = stride * 32 * math.ceil(cells / 32)
    generator = torch.Generator().manual_seed(seed)
    scene = torch.rand(1, 3, HEIGHT, width + stride * k, generator=generator)
    left = torch.rand(1, 3, HEIGHT, width, generator=generator)
    # moved(x) = right(x - stride * k): the scene seen stride * k pixels further right.
    right, moved = scene[..., stride * k :], scene[..., :width]
    with torch.no_grad():
        feat_left = model.features(left)
        cost = model.matching_cost(feat_left, model.features(right), [s + k for s in moved_shifts])
        cost_moved = model.matching_cost(feat_left, model.features(moved), moved_shifts)
    # Column x of slice s reads right columns x - s - radius .. x - s + radius, which must lie
    # inside both images (the moved one lacks the first k); one interior for every slice, so
    # that a model may couple its slices (it must still move them together).
    columns = width // stride
    interior = slice(moved_shifts[-1] + k + radius, columns - radius)
    expected = stereo_case.expects("shift")
    agrees, detail = _compare(cost[..., interior], cost_moved[..., interior], expected)
    _check(
        agrees,
        expected,
        "shift",
        f"right image moved by {stride * k} px, shifts {moved_shifts} vs "
        f"{[s + k for s in moved_shifts]}, columns {interior.start}..{interior.stop - 1}: {detail}",
    )
