"""l_pseudo: L1 on labelled pixels at every level, with the label resampled per level."""

import pytest
import torch

from mvsself.losses import PseudoDepthLoss
from mvsself.losses.pseudo import label_at


def test_zero_at_the_label_and_unlabelled_pixels_do_not_count():
    label = torch.full((1, 8, 8), 500.0)
    label[:, :, :4] = 0  # no label on the left half
    depths = [label.clone() + 0.0, torch.full((1, 4, 4), 500.0)]
    depths[0][:, :, :4] = 123.0  # wrong where there is no label: ignored
    terms = PseudoDepthLoss()(depths, label)
    assert terms["total"] == 0
    assert abs(terms["labelled"] - 0.5) < 1e-6


def test_l1_per_level_is_a_mean_over_labelled_pixels_and_levels_sum():
    label = torch.full((2, 8, 8), 500.0)
    depths = [torch.full((2, 8, 8), 503.0, requires_grad=True), torch.full((2, 4, 4), 490.0, requires_grad=True)]
    terms = PseudoDepthLoss()(depths, label)
    torch.testing.assert_close(terms["level0"], torch.tensor(3.0))
    torch.testing.assert_close(terms["level1"], torch.tensor(10.0))
    torch.testing.assert_close(terms["total"], torch.tensor(13.0))
    terms["total"].backward()
    assert (depths[0].grad > 0).all() and (depths[1].grad < 0).all()


def test_a_coarser_level_gets_the_label_at_its_pixel_centres():
    v, u = torch.meshgrid(torch.arange(8.0), torch.arange(8.0), indexing="ij")
    label = (500 + 2 * u - 3 * v)[None]  # a slanted plane: depth linear in the pixel coordinates
    half = label_at(label, (4, 4))
    centre = 2 * torch.arange(4.0) + 0.5  # level pixel centres in fine pixels
    expected = 500 + 2 * centre[None, :] - 3 * centre[:, None]
    torch.testing.assert_close(half[0], expected)
    quarter = label_at(label, (2, 2))
    centre = 4 * torch.arange(2.0) + 1.5
    torch.testing.assert_close(quarter[0], 500 + 2 * centre[None, :] - 3 * centre[:, None])
    assert label_at(label, (8, 8)) is label


def test_a_block_across_an_edge_or_a_hole_gets_no_coarse_label():
    label = torch.full((1, 4, 4), 500.0)
    label[0, :, 3] = 700.0  # a depth edge inside the right-hand blocks
    label[0, 3, 0] = 0.0  # an unlabelled pixel in the bottom-left block
    half = label_at(label, (2, 2))
    assert half.tolist() == [[[500.0, 0.0], [0.0, 0.0]]]
    odd = label_at(torch.arange(1.0, 10.0).reshape(1, 3, 3), (2, 2))  # not an integer factor: nearest
    assert odd.shape == (1, 2, 2) and (odd > 0).all()


def test_smooth_l1_is_quadratic_below_beta_and_l1_above():
    label = torch.full((1, 4, 4), 100.0)
    label[0, 0, 0] = 0  # unlabelled
    depth = label.clone()
    depth[0, 1] += 0.5  # 4 pixels off by 0.5: 0.5 * 0.5**2 / 1 = 0.125 each
    depth[0, 2] -= 3.0  # 4 pixels off by 3: 3 - 0.5 = 2.5 each
    depth[0, 0, 0] = 7.0  # unlabelled: ignored
    smooth = PseudoDepthLoss("smooth_l1", beta=1.0)([depth], label)
    plain = PseudoDepthLoss("l1")([depth], label)
    assert smooth["total"].item() == pytest.approx((4 * 0.125 + 4 * 2.5) / 15)
    assert plain["total"].item() == pytest.approx((4 * 0.5 + 4 * 3.0) / 15)
    with pytest.raises(ValueError, match="l1"):
        PseudoDepthLoss("l2")
