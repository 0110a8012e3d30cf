"""Feature Net: shapes, sliding SPP pooling, and features that move with the image."""

import pytest
import torch

from dicc.models.features import FeatureNet, sliding_average


def _clipped_mean_by_hand(x, kernel):
    height, width = x.shape[-2:]
    half = kernel // 2
    out = torch.empty_like(x)
    for i in range(height):
        for j in range(width):
            rows = slice(max(0, i - half), min(height, i - half + kernel))
            cols = slice(max(0, j - half), min(width, j - half + kernel))
            out[..., i, j] = x[..., rows, cols].mean(dim=(-2, -1))
    return out


@pytest.mark.parametrize(("kernel", "size"), [(4, (5, 7)), (16, (6, 20)), (64, (3, 5))])
def test_sliding_average_is_the_clipped_window_mean(kernel, size):
    x = torch.randn(1, 2, *size, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(sliding_average(x, kernel), _clipped_mean_by_hand(x, kernel), atol=1e-5)


def test_feature_net_shape_and_grid():
    net = FeatureNet().eval()
    with torch.no_grad():
        assert net(torch.rand(2, 3, 48, 99)).shape == (2, 32, 16, 33)
        assert net(torch.rand(1, 1, 9, 12)).shape == (1, 32, 3, 4)


def test_features_move_with_the_image_by_whole_cells():
    # Moving the image by 6 px moves the features by 2 cells, exactly, away from the borders:
    # the reason SPP pools with a sliding window (see dicc.models.features).
    torch.manual_seed(0)
    net = FeatureNet().eval()
    scene = torch.rand(1, 3, 24, 3 * 200)
    with torch.no_grad():
        a = net(scene[..., 6:])
        b = net(scene[..., : 3 * 198])
    # The receptive field reaches 32 (SPP) + 14 (dilations) + 1 cells from each column.
    margin = 48
    assert torch.allclose(a[..., margin : 198 - margin - 2], b[..., margin + 2 : 198 - margin])
