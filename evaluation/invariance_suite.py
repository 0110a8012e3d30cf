"""Displacement-invariance suite: property tests of a stereo network's cost computation.

Run on the project's models (``pytest -m invariance`` in this repository) or on your own:

    pytest --pyargs dicc.evaluation.invariance_suite -m invariance --stereo-model pkg.mod:make

(any spec of :func:`dicc.hub.resolve.resolve_model` works: checkpoints, TorchScript, ...).
The suite applies to a network that exposes

- ``features(image) -> (B, C, h, w)``: image (B, 3, H, W) in [0, 1]; the suite uses H = 48
  (``--invariance-height``) and W a multiple of 96, and reads the feature stride as W / w;
- ``matching_cost(feat_left, feat_right, shifts) -> (B, len(shifts), h, w)``: one cost slice
  per integer shift, in the given order, slice i comparing left (y, x) with right
  (y, x - shifts[i]);
- optionally ``matching_mode`` (``parallel`` / ``chunked``) and ``chunk_size`` attributes.

A network without ``features`` / ``matching_cost`` (a regression net) is skipped with the
reason: the black-box suite ``dicc.evaluation.matching_suite`` (``-m matching``) applies to it.

Properties (each a hypothesis test of ``--invariance-examples`` examples, derandomized unless
``--invariance-seed`` is given; the model is in eval mode, float32):

- ``permutation``: permuting the shifts permutes the cost slices the same way.
- ``chunked``: chunked matching equals parallel matching for every chunk size.
- ``locality``: the slice of shift s depends only on the left features and the right features
  shifted by s: changing right features that shift s never sees leaves it unchanged.
- ``shift``: shifting the right image by ``stride * k`` pixels moves the cost volume by k
  slices. Compared only away from the image borders: columns whose cost reads (through the
  model's receptive field, measured with a gradient probe) pixels that enter or leave the image
  with the shift are excluded.
- ``forward_cost``: where ``forward`` returns ``cost`` (B, D', h, w), it equals
  ``matching_cost(features(left), features(right), range(D'))`` on the same inputs (padded to
  the network's input multiple): the properties above then hold for the cost the network
  really uses. A network whose forward puts more computation (3D convolutions, say) over a
  clean ``matching_cost`` fails it. Skipped where forward returns no cost.

Tolerance: two costs agree when |a - b| <= 1e-6 + 1e-4 * max|cost|. A known violation
(Baseline3D, whose 3D convolutions mix neighbouring shifts, in the project's default run) must
exceed 100 times that tolerance: the negative control that shows the tests can fail.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import hypothesis
import pytest
import torch
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from dicc.evaluation.pytest_plugin import InvarianceOptions, StereoCase
from dicc.models.inputs import pad_to_multiple

SMALL_WIDTH = 96  # image columns for the properties that need no border exclusion
REL_TOL, ABS_TOL = 1e-4, 1e-6
VIOLATION_FACTOR = 100

seeds = st.integers(0, 2**31 - 1)


def _explore(options: InvarianceOptions, check: Callable[..., None], share: float = 1.0,
             **strategies: Any) -> None:
    """Run the hypothesis test ``check(**drawn)`` over ``strategies``, drawing ``share`` of the
    session's ``--invariance-examples`` (at least one), derandomized unless a seed is given."""
    test = given(**strategies)(check)
    test = settings(
        max_examples=max(1, round(share * options.examples)),
        deadline=None,
        derandomize=options.seed is None,
        database=None,
        # No shrinking: the first failing example is reported as found, so that a failing
        # model (and the negative control) costs no more than a passing one.
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=[HealthCheck.too_slow],
    )(test)
    if options.seed is not None:
        test = hypothesis.seed(options.seed)(test)
    test()


def _images(seed: int, count: int, height: int, width: int, batch: int = 1) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return [torch.rand(batch, 3, height, width, generator=generator) for _ in range(count)]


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
    return diff <= limit, f"max difference {diff:.3g} (tolerance {limit:.3g})"


def _require_api(case: StereoCase) -> Any:
    """The network of ``case``; skips the test (with the reason) where it exposes no
    ``features()`` / ``matching_cost()``."""
    network = case.network
    missing = [n for n in ("features", "matching_cost") if not callable(getattr(network, n, None))]
    if missing:
        pytest.skip(
            f"{case.id} exposes no {'()/'.join(missing)}(): the invariance suite does not "
            "apply; run -m matching (dicc.evaluation.matching_suite)"
        )
    return network


@functools.cache
def _feature_stride(model, height: int) -> int:
    (image,) = _images(0, 1, height, SMALL_WIDTH)
    with torch.no_grad():
        width = model.features(image).shape[-1]
    if SMALL_WIDTH % width:
        pytest.fail(f"features() of a {SMALL_WIDTH}-pixel-wide image is {width} wide: no stride")
    return SMALL_WIDTH // width


@functools.cache
def _right_radius(model, height: int, block: int = 32) -> int | None:
    """How many feature cells to either side of the compared right cell a cost cell reads,
    measured as the extent of d cost / d right image for a block of ``block`` columns (which
    covers every alignment of a stride-2 pyramid up to 32) of the slice of shift 0, computed
    among shifts 0..3 (a model may couple slices). None: wider than the probe."""
    stride = _feature_stride(model, height)
    for cells in (512, 1024):
        width = stride * cells
        left, right = _images(1, 2, height, width)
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
def test_permuting_shifts_permutes_cost_slices(stereo_case, invariance):
    model = _require_api(stereo_case)
    expected = stereo_case.expects("permutation")

    def check(shifts, data, seed):
        order = data.draw(st.permutations(range(len(shifts))), label="order")
        assume(list(order) != sorted(order))
        left, right = _images(seed, 2, invariance.height, SMALL_WIDTH, batch=2)
        with torch.no_grad():
            feat_left, feat_right = model.features(left), model.features(right)
            cost = model.matching_cost(feat_left, feat_right, shifts)
            permuted = model.matching_cost(feat_left, feat_right, [shifts[i] for i in order])
        agrees, detail = _compare(cost[:, list(order)], permuted, expected)
        _check(agrees, expected, "permutation",
               f"shifts {shifts} reordered {list(order)}: {detail}")

    _explore(invariance, check, data=st.data(), seed=seeds,
             shifts=st.lists(st.integers(-8, 16), min_size=2, max_size=6, unique=True))


@pytest.mark.invariance
def test_chunked_matching_equals_parallel(stereo_case, invariance):
    model = _require_api(stereo_case)
    if not hasattr(model, "matching_mode"):
        pytest.skip(f"{stereo_case.id} has no matching_mode: nothing to compare")
    expected = stereo_case.expects("chunked")

    def check(shifts, chunk_size, seed):
        left, right = _images(seed, 2, invariance.height, SMALL_WIDTH)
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
        agrees, detail = _compare(parallel, chunked, expected)
        _check(agrees, expected, "chunked", f"shifts {shifts}, chunk_size {chunk_size}: {detail}")

    _explore(invariance, check, chunk_size=st.integers(1, 8), seed=seeds,
             shifts=st.lists(st.integers(-6, 12), min_size=1, max_size=7, unique=True))


@pytest.mark.invariance
def test_cost_slice_depends_only_on_its_shift(stereo_case, invariance):
    model = _require_api(stereo_case)
    expected = stereo_case.expects("locality")

    def check(shift, others, data, seed):
        # Shift s compares right column x - s with left column x: a positive s never sees
        # the last s right columns, a negative s never the first -s. The witness shift sees
        # part of that band, so the perturbation is visible to the model.
        witness = shift - 1 if shift > 0 else shift + 1
        shifts = list(dict.fromkeys([shift, witness, *others]))
        shifts = data.draw(st.permutations(shifts), label="shifts")
        left, right = _images(seed, 2, invariance.height, SMALL_WIDTH)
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
            f"changing right features in columns {unseen.start}..{unseen.stop - 1} did not "
            f"change the slice of shift {witness}, which compares them: the model ignores its "
            "features"
        )
        agrees, detail = _compare(cost[:, i], cost_changed[:, i], expected)
        _check(
            agrees,
            expected,
            "locality",
            f"slice of shift {shift} (shifts {shifts}) after changing right columns "
            f"{unseen.start}..{unseen.stop - 1} it never sees: {detail}",
        )

    _explore(invariance, check, data=st.data(), seed=seeds,
             shift=st.integers(-6, 8).filter(bool),
             others=st.lists(st.integers(-8, 10), max_size=3, unique=True))


@pytest.mark.invariance
def test_shifting_right_image_moves_cost_volume(stereo_case, invariance):
    model = _require_api(stereo_case)
    height = invariance.height
    stride = _feature_stride(model, height)
    radius = _right_radius(model, height)
    if radius is None:
        pytest.skip(f"{stereo_case.id}: receptive field wider than the probe, no interior")
    expected = stereo_case.expects("shift")

    def check(k, first, count, seed):
        moved_shifts = list(range(first, first + count))
        cells = k + moved_shifts[-1] + 2 * radius + 16  # 16 interior columns at least
        width = stride * 32 * math.ceil(cells / 32)
        generator = torch.Generator().manual_seed(seed)
        scene = torch.rand(1, 3, height, width + stride * k, generator=generator)
        left = torch.rand(1, 3, height, width, generator=generator)
        # moved(x) = right(x - stride * k): the scene seen stride * k pixels further right.
        right, moved = scene[..., stride * k :], scene[..., :width]
        with torch.no_grad():
            feat_left = model.features(left)
            cost = model.matching_cost(feat_left, model.features(right),
                                       [s + k for s in moved_shifts])
            cost_moved = model.matching_cost(feat_left, model.features(moved), moved_shifts)
        # Column x of slice s reads right columns x - s - radius .. x - s + radius, which must
        # lie inside both images (the moved one lacks the first k); one interior for every
        # slice, so that a model may couple its slices (it must still move them together).
        columns = width // stride
        interior = slice(moved_shifts[-1] + k + radius, columns - radius)
        agrees, detail = _compare(cost[..., interior], cost_moved[..., interior], expected)
        _check(
            agrees,
            expected,
            "shift",
            f"right image moved by {stride * k} px, shifts {moved_shifts} vs "
            f"{[s + k for s in moved_shifts]}, columns {interior.start}..{interior.stop - 1}: "
            f"{detail}",
        )

    _explore(invariance, check, share=0.5, k=st.integers(1, 4), first=st.integers(0, 3),
             count=st.integers(1, 4), seed=seeds)


@pytest.mark.invariance
def test_forward_returns_the_matching_cost(stereo_case, invariance):
    network = _require_api(stereo_case)
    adapter = stereo_case.model
    expected = stereo_case.expects("forward_cost")
    # The network sees its input padded to its multiple: pad first, so that forward and
    # features() read the very same pixels.
    left, right = (pad_to_multiple(x, adapter.input_multiple)
                   for x in _images(0, 2, invariance.height, SMALL_WIDTH))
    try:
        with torch.no_grad():
            out = adapter(left, right)
    except NotImplementedError:
        pytest.skip(f"{stereo_case.id} has no forward(): nothing to compare")
    if "cost" not in out:
        pytest.skip(f"{stereo_case.id}: forward returns no cost, nothing to compare")

    def check(seed):
        pair = (pad_to_multiple(x, adapter.input_multiple)
                for x in _images(seed, 2, invariance.height, SMALL_WIDTH))
        left, right = pair
        with torch.no_grad():
            cost = adapter(left, right)["cost"]
            clean = network.matching_cost(network.features(left), network.features(right),
                                          range(cost.shape[1]))
        if clean.shape != cost.shape:
            agrees, detail = False, (f"forward's cost is {tuple(cost.shape)}, matching_cost's "
                                     f"{tuple(clean.shape)}")
        else:
            agrees, detail = _compare(clean, cost, expected)
        _check(agrees, expected, "forward_cost",
               f"forward's cost vs matching_cost over shifts 0..{cost.shape[1] - 1}: {detail}")

    _explore(invariance, check, share=0.5, seed=seeds)
