"""Output contract of every model: keys, shapes, value ranges, padding, grayscale, dtypes."""

import math

import pytest
import torch

import dicc
from dicc.models.projection import project, upsample

SMALL_MAX_DISP = 24  # D' = 8 candidates

COST_MODELS = ["dicc", "dicc-norefine", "dicc-refine", "dicc-warp", "baseline3d", "ssd"]
REFINED = {"dicc", "dicc-refine", "dicc-warp"}


def _run(name, left, right, **options):
    torch.manual_seed(0)
    model = dicc.build_model(name, max_disp=SMALL_MAX_DISP, **options).eval()
    with torch.no_grad():
        return model, model(left, right)


@pytest.mark.parametrize("name", COST_MODELS)
def test_cost_volume_outputs_on_an_odd_size(name):
    # 50 x 101 pads to 96 x 144 for DICC/Baseline3D (multiples of 48), 51 x 102 for SSD (of 3).
    generator = torch.Generator().manual_seed(1)
    left, right = (torch.rand(2, 3, 50, 101, generator=generator) for _ in range(2))
    model, out = _run(name, left, right)
    padded = (96, 144) if name != "ssd" else (51, 102)
    assert set(out) == {"disp", "disp_coarse", "cost", "entropy"}
    for key in ("disp", "disp_coarse", "entropy"):
        assert out[key].shape == (2, 50, 101) and out[key].dtype == torch.float32
    assert out["cost"].shape == (2, SMALL_MAX_DISP // 3, padded[0] // 3, padded[1] // 3)
    assert torch.isfinite(out["cost"]).all()
    # Soft-argmin lies between the first and the last candidate, x3 at full resolution.
    assert out["disp_coarse"].min() >= 0 and out["disp_coarse"].max() <= SMALL_MAX_DISP - 3
    assert out["disp"].min() >= 0
    assert out["entropy"].min() >= 0 and out["entropy"].max() <= math.log(8) + 1e-5
    assert (out["disp"] is out["disp_coarse"]) == (name not in REFINED)


def test_disp_coarse_is_the_upsampled_soft_argmin_times_three(small_pair):
    model, out = _run("dicc", *small_pair)
    disp_grid, entropy_grid = project(out["cost"])
    assert torch.allclose(out["disp_coarse"], upsample(disp_grid, (48, 96), scale=3), atol=1e-5)
    assert torch.allclose(out["entropy"], upsample(entropy_grid, (48, 96)), atol=1e-6)
    # The cost volume is the matching cost of shifts 0..D'-1 on the features.
    with torch.no_grad():
        feat_left, feat_right = model.features(small_pair[0]), model.features(small_pair[1])
        cost = model.matching_cost(feat_left, feat_right, range(8))
    assert torch.allclose(out["cost"], cost, atol=1e-6)


def test_regression_outputs():
    generator = torch.Generator().manual_seed(2)
    left, right = (torch.rand(1, 3, 70, 130, generator=generator) for _ in range(2))
    _, out = _run("regression", left, right)
    assert set(out) == {"disp", "disp_coarse"}
    for value in out.values():
        assert value.shape == (1, 70, 130)
        assert value.min() >= 0 and value.max() <= SMALL_MAX_DISP
    assert not torch.equal(out["disp"], out["disp_coarse"])


@pytest.mark.parametrize("name", ["dicc", "regression", "ssd"])
def test_grayscale_is_replicated(name):
    generator = torch.Generator().manual_seed(4)
    gray = tuple(torch.rand(1, 1, 64, 96, generator=generator) for _ in range(2))
    _, out_gray = _run(name, *gray)
    _, out_rgb = _run(name, gray[0].expand(-1, 3, -1, -1), gray[1].expand(-1, 3, -1, -1))
    for key in out_gray:
        assert torch.allclose(out_gray[key], out_rgb[key], atol=1e-6)


def test_float64_input_runs_in_the_model_dtype(small_pair):
    _, out = _run("dicc-norefine", *(image.double() for image in small_pair))
    assert out["disp"].dtype == torch.float32


def test_padding_does_not_move_disparities():
    # The same content with 10 extra columns on the right (cropped away) leaves the left part
    # of the coarse disparity unchanged away from the padded border (SSD: local support).
    generator = torch.Generator().manual_seed(3)
    left, right = (torch.rand(1, 1, 48, 106, generator=generator) for _ in range(2))
    _, wide = _run("ssd", left, right)
    _, narrow = _run("ssd", left[..., :96], right[..., :96])
    assert torch.allclose(wide["disp_coarse"][..., :84], narrow["disp_coarse"][..., :84])


def test_training_mode_backpropagates_into_every_part(small_pair):
    torch.manual_seed(0)
    model = dicc.build_model("dicc-warp", max_disp=6).train()
    out = model(*small_pair)
    (out["disp"].mean() + out["disp_coarse"].mean()).backward()
    for name, child in model.named_children():
        grads = [p.grad for p in child.parameters()]
        assert all(g is not None for g in grads), name
        assert any(g.abs().sum() > 0 for g in grads), name
