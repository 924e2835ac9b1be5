import numpy as np

from mvsself.eval.regions import depth_edges, region_depth_errors


def _step_scene():
    """Two fronto-parallel planes, 100 on the left half and 200 on the right; the object is the right half."""
    gt = np.full((10, 20), 100.0)
    gt[:, 10:] = 200.0
    mask = np.zeros_like(gt, bool)
    mask[:, 10:] = True
    return gt, mask


def test_depth_edges_are_the_pixels_within_edge_px_of_a_jump():
    gt, _ = _step_scene()
    edges = depth_edges(gt, edge_px=2, edge_jump=0.02)
    np.testing.assert_array_equal(np.where(edges[0])[0], np.arange(7, 13))  # the jump between 9 and 10, +-2 more
    assert edges.all(axis=0)[7:13].all()
    assert not depth_edges(gt * (1 + 0.001 * np.arange(20)), 2, 0.02)[:, :7].any()  # a gentle slope is none
    holes = np.full((5, 5), 50.0)
    holes[2, 2] = 0.0
    assert depth_edges(holes, 0, 0.02).sum() == 4  # the neighbours of a pixel without depth; it has none itself


def test_each_region_gets_its_own_error_bias_and_share():
    gt, mask = _step_scene()
    depth = np.where(mask, gt + 1.0, gt - 3.0)
    errors = region_depth_errors({0: depth}, {0: gt}, {0: mask}, [2.0], edge_px=2)
    assert errors["objects/median_bias"] == 1.0 and errors["objects/abs_err"] == 1.0
    assert errors["background/median_bias"] == -3.0 and errors["background/within_2"] == 0.0
    assert errors["objects/within_2"] == 1.0
    assert errors["objects/share"] == 0.5 and errors["edges/share"] == 6 / 20
    assert errors["interior/abs_err"] == (7 * 3.0 + 7 * 1.0) / 14
    assert errors["silhouettes/share"] == 3 / 20 and errors["silhouettes/median_bias"] == 1.0  # columns 10-12
    without_masks = region_depth_errors({0: depth}, {0: gt}, None, [2.0])
    assert "objects/abs_err" not in without_masks and "silhouettes/abs_err" not in without_masks
    assert "edges/abs_err" in without_masks
