"""Label strategies (mesh, consistency, soft), the labels' spreads, their losses and round-by-round values:
known answers on a plane seen by noise-free cameras, on the tiny synthetic scenes and on hand-made gradients."""

from pathlib import Path

import numpy as np
import pytest
import torch

from mvsself.data.dataset import pseudo_label_path, pseudo_spread_path
from mvsself.io import MVSFormatError, read_pfm, write_pfm
from mvsself.losses.pseudo import PseudoDepthLoss
from mvsself.pseudo import ConsistencyLabels, Fusion, Inference, MeshLabels, PseudoLabeler, RoundLayout
from mvsself.recon import ConsistencyFilter, PoissonSurface

from support import OracleNet, tiny_datamodule

PLANE_DEPTH = 500.0  # every camera looks along +z at the plane z = 0 from z = -500


def _plane_views(offsets: dict[int, float] | None = None, n_views: int = 5):
    """``n_views`` cameras translated sideways (identity rotation) over a fronto-parallel plane: every pixel's
    depth is ``PLANE_DEPTH``, plus ``offsets[view]`` where given (a view that is wrong by that much)."""
    H, W = 24, 32
    K = np.array([[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]])
    maps = {}
    for v in range(n_views):
        cam_T_world = np.eye(4)
        cam_T_world[:3, 3] = [-4.0 * v, 2.0 * (v % 2), PLANE_DEPTH]  # camera centre (4v, -2(v%2), -500)
        depth = np.full((H, W), PLANE_DEPTH + (offsets or {}).get(v, 0.0), np.float32)
        maps[v] = (depth, K, cam_T_world, None)
    pairs = {v: [(u, 1.0) for u in maps if u != v] for v in maps}
    return maps, pairs


def test_a_plane_seen_by_noise_free_views_gives_labels_on_it_with_zero_spread():
    maps, pairs = _plane_views()
    fused = ConsistencyFilter(r_max=0.5, n_min=2, average=True).fuse_view(0, maps, pairs)
    kept = fused.emitted
    assert kept.mean() > 0.5  # the pixels the others see
    np.testing.assert_allclose(fused.depth[kept], PLANE_DEPTH, atol=1e-3)
    assert np.abs(fused.spread[kept]).max() < 1e-3
    assert (fused.spread[~kept] == 0).all()


def test_a_view_that_disagrees_is_left_out_of_the_label_and_its_spread():
    maps, pairs = _plane_views({2: 10.0})  # view 2 is 10 units off: beyond r_max
    fused = ConsistencyFilter(r_max=0.5, n_min=2, average=True).fuse_view(0, maps, pairs)
    kept = fused.emitted
    np.testing.assert_allclose(fused.depth[kept], PLANE_DEPTH, atol=1e-3)
    assert np.abs(fused.spread[kept]).max() < 1e-3


def test_the_spread_is_the_standard_deviation_of_the_agreeing_depths():
    maps, pairs = _plane_views({3: 0.3})  # view 3 agrees within r_max, 0.3 off
    check = ConsistencyFilter(r_max=0.5, n_min=3, average=True)
    fused = check.fuse_view(0, maps, pairs)
    every = fused.emitted  # all four sources agree (n_min=3 keeps only pixels seen by all)
    depths = np.array([0, 0, 0, 0.3])  # the reference and sources 1, 2, 4 on the plane, source 3 off
    assert every.any()
    np.testing.assert_allclose(fused.depth[every], PLANE_DEPTH + depths.sum() / 5, atol=2e-3)
    expected = np.sqrt(((np.append(depths, 0) - depths.sum() / 5) ** 2).mean())  # population std of the 5
    np.testing.assert_allclose(fused.spread[every], expected, atol=2e-3)


def _labeler(**overrides):
    parts = dict(
        inference=Inference(image_set="train", n_src_views=2),
        consistency=ConsistencyFilter(r_max=1.0, n_min=1, n_neighbors=4),
        fusion=Fusion(knn=12),
        surface=PoissonSurface(depth=7, density_quantile=0.02, min_points=100, n_threads=1),
    )
    parts.update(overrides)
    return PseudoLabeler(**parts)


def test_consistency_labels_are_the_filtered_depths_and_soft_ones_add_their_spread(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    net = OracleNet(scene)
    hard = _labeler(labels=ConsistencyLabels()).run(net, dm, tmp_path / "hard", progress=False)
    soft = _labeler(labels=ConsistencyLabels(spread=True)).run(net, dm, tmp_path / "soft", progress=False)
    without_mlf = _labeler(surface=None).run(net, dm, tmp_path / "off", progress=False)
    assert not (tmp_path / "hard" / "surface").exists()  # no mesh made
    assert hard.metrics["abs_err"] < 1e-3  # exact ground truth, filtered
    for v in sorted(scene.pairs):
        label = read_pfm(pseudo_label_path(hard.labels_dir, scene.name, v))
        np.testing.assert_array_equal(label, read_pfm(pseudo_label_path(soft.labels_dir, scene.name, v)))
        np.testing.assert_array_equal(label, read_pfm(pseudo_label_path(without_mlf.labels_dir, scene.name, v)))
        assert not pseudo_spread_path(hard.labels_dir, scene.name, v).exists()
        spread = read_pfm(pseudo_spread_path(soft.labels_dir, scene.name, v))
        assert spread.shape == label.shape and (spread[label == 0] == 0).all() and (spread >= 0).all()
    # exact depths agree up to the resampling of the neighbours' maps: far inside r_max = 1
    assert soft.metrics["spread_median"] < 0.2


def test_mesh_labels_with_a_spread_give_unchecked_surface_the_unchecked_spread(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    plain = _labeler().run(OracleNet(scene), dm, tmp_path / "plain", progress=False)
    spread_labeler = _labeler(labels=MeshLabels(spread=True, unchecked_spread=5.0))
    result = spread_labeler.run(OracleNet(scene), dm, tmp_path / "spread", progress=False)
    unchecked = checked = 0
    for v in sorted(scene.pairs):
        label = read_pfm(pseudo_label_path(result.labels_dir, scene.name, v))
        np.testing.assert_array_equal(label, read_pfm(pseudo_label_path(plain.labels_dir, scene.name, v)))
        spread = read_pfm(pseudo_spread_path(result.labels_dir, scene.name, v))
        unchecked += int((spread == 5.0).sum())
        checked += int(((spread < 5.0) & (label > 0)).sum())
        assert (spread[label == 0] == 0).all()
    assert unchecked > 0 and checked > unchecked  # the surface bridges some pixels no view checked
    with pytest.raises(ValueError, match="unchecked_spread"):
        MeshLabels(spread=True)


def _beside_the_papers_labels(tiny_synthetic, tmp_path, labels: MeshLabels):
    """A tiny training scene's oracle round with the paper's labels (into ``plain/``) and with ``labels`` (into
    ``other/``): the scene, both results, and per view (view, the paper's label, the other label)."""
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    plain = _labeler().run(OracleNet(scene), dm, tmp_path / "plain", progress=False)
    other = _labeler(labels=labels).run(OracleNet(scene), dm, tmp_path / "other", progress=False)
    views = [
        (v, *(read_pfm(pseudo_label_path(r.labels_dir, scene.name, v)) for r in (plain, other)))
        for v in sorted(scene.pairs)
    ]
    return scene, plain, other, views


def test_an_edge_margin_takes_the_labels_near_their_own_depth_edges_out_and_keeps_the_rest(tiny_synthetic, tmp_path):
    from mvsself.eval.regions import depth_edges

    _, plain, margin, views = _beside_the_papers_labels(tiny_synthetic, tmp_path, MeshLabels(edge_margin=1))
    removed = 0
    for _, full, kept in views:
        near = depth_edges(full, 1, 0.02)
        assert near.any() and (kept[near] == 0).all()  # every labelled pixel within a pixel of an edge: out
        np.testing.assert_array_equal(kept[~near], full[~near])  # the others as the mesh gave them
        removed += int(near.sum())
    assert margin.metrics["coverage"] < plain.metrics["coverage"] and removed > 0
    with pytest.raises(ValueError, match="edge_margin"):
        MeshLabels(edge_margin=-1)


def test_support_px_keeps_the_mesh_labels_within_that_many_pixels_of_the_views_own_filtered_depths(
    tiny_synthetic, tmp_path
):
    import scipy.ndimage

    from mvsself.data.transforms import resize_depth

    scene, plain, near, views = _beside_the_papers_labels(tiny_synthetic, tmp_path, MeshLabels(support_px=1))
    removed = 0
    for v, full, kept in views:
        filtered = resize_depth(read_pfm(RoundLayout(tmp_path / "other").filtered(scene.name, v)), full.shape[::-1])
        within = scipy.ndimage.binary_dilation(filtered > 0, np.ones((3, 3), bool))  # a pixel, diagonals included
        assert (kept[~within] == 0).all()  # nothing farther than a pixel from the view's own filtered depths
        np.testing.assert_array_equal(kept[within], full[within])  # within it: the mesh's label, unchanged
        removed += int(((full > 0) & ~within).sum())
    assert removed > 0 and near.metrics["coverage"] < plain.metrics["coverage"]
    with pytest.raises(ValueError, match="support_px"):
        MeshLabels(support_px=-1)


def test_the_default_strategy_is_the_papers_mesh_with_the_same_stages():
    default, explicit = _labeler(), _labeler(labels=MeshLabels())
    assert default.labels == explicit.labels and not default.labels.spread


def test_soft_loss_gradient_vanishes_at_the_label_and_scales_with_the_inverse_spread():
    label = torch.full((1, 2, 2), 100.0)
    spread = torch.tensor([[[0.0, 1.0], [2.0, 4.0]]])
    loss = PseudoDepthLoss("gaussian_nll", min_spread=0.5)
    at_label = label.clone().requires_grad_(True)
    loss([at_label], label, spread)["total"].backward()
    assert torch.equal(at_label.grad, torch.zeros_like(label))
    offset = (label + 0.3).requires_grad_(True)
    loss([offset], label, spread)["total"].backward()
    sigma2 = spread.square() + 0.25
    torch.testing.assert_close(offset.grad, 0.3 / sigma2 / 4)  # (D - label) / sigma^2, mean over 4 labels
    weighted = PseudoDepthLoss("weighted_l1", min_spread=0.5)
    offset.grad = None
    weighted([offset], label, spread)["total"].backward()
    torch.testing.assert_close(offset.grad, 0.5 / sigma2.sqrt() / 4)  # L1's sign, weighted by min_spread / sigma


def test_spread_losses_read_each_levels_spread_as_the_block_mean_and_need_one():
    label = torch.full((1, 4, 4), 100.0)
    spread = torch.zeros(1, 4, 4)
    spread[0, :2, :2] = 2.0  # one 2x2 block's spread
    coarse = (torch.full((1, 2, 2), 101.0)).requires_grad_(True)
    PseudoDepthLoss("gaussian_nll", min_spread=1.0)([coarse], label, spread)["total"].backward()
    expected = 1.0 / torch.tensor([[[5.0, 1.0], [1.0, 1.0]]]) / 4
    torch.testing.assert_close(coarse.grad, expected)
    with pytest.raises(ValueError, match="spread"):
        PseudoDepthLoss("gaussian_nll")([coarse], label)
    with pytest.raises(ValueError, match="min_spread"):
        PseudoDepthLoss("weighted_l1", min_spread=0)


def test_the_data_serves_a_labels_spread_and_names_a_malformed_one(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    result = _labeler(labels=ConsistencyLabels(spread=True)).run(OracleNet(scene), dm, tmp_path / "r", progress=False)
    dm.use_pseudo_labels(result.labels_dir)
    dataset = dm.dataset("train", depth_source="pseudo", pseudo_dir=result.labels_dir)
    sample = dataset[0]
    view = int(sample["view_ids"][0])
    expected = read_pfm(pseudo_spread_path(result.labels_dir, sample["scene"], view))
    np.testing.assert_array_equal(sample["depth_spread"].numpy(), expected)
    bad = pseudo_spread_path(result.labels_dir, sample["scene"], view)
    write_pfm(bad, np.zeros((3, 3), np.float32))
    with pytest.raises(MVSFormatError, match=bad.name):
        dataset[0]


def test_per_round_values_give_each_round_its_own_thresholds():
    per_round = {"consistency": {"r_max": [2.0, 1.0]}, "labels": {"spread": [False, True]}}
    labeler = _labeler(labels=ConsistencyLabels(), per_round=per_round)
    first, second = labeler.for_round(1), labeler.for_round(2)
    assert (first.consistency.r_max, second.consistency.r_max) == (2.0, 1.0)
    assert (first.labels.spread, second.labels.spread) == (False, True)
    assert isinstance(second.labels, ConsistencyLabels)
    assert second.consistency.n_min == labeler.consistency.n_min  # the rest is the labeler's own
    labeler.check_rounds(2)
    with pytest.raises(ValueError, match="one per round is 3"):
        labeler.check_rounds(3)
    with pytest.raises(ValueError, match="has no field 'rmax'"):
        _labeler(per_round={"consistency": {"rmax": [1.0]}})
    with pytest.raises(ValueError, match="no surface"):
        _labeler(surface=None, per_round={"surface": {"depth": [7]}})


def test_the_callback_checks_per_round_lists_and_makes_each_round_with_its_values(monkeypatch, tmp_path):
    from mvsself.callbacks import PseudoLabelCallback

    labeler = _labeler(per_round={"consistency": {"n_min": [1, 3]}})
    with pytest.raises(ValueError, match="one per round is 3"):
        PseudoLabelCallback(labeler, str(tmp_path), rounds=3)
    callback = PseudoLabelCallback(labeler, str(tmp_path), rounds=2)
    made = []

    def run(self, net, datamodule, round_dir, previous=None, progress=True):
        made.append(self.consistency.n_min)
        from mvsself.pseudo import RoundResult

        return RoundResult(Path(round_dir) / "labels", {})

    monkeypatch.setattr(PseudoLabeler, "run", run)
    trainer = type("Trainer", (), {"is_global_zero": True, "loggers": [], "datamodule": None, "global_step": 0})()
    module = type("Module", (), {"net": None})()
    callback._make_round(1, trainer, module)
    callback._make_round(2, trainer, module)
    assert made == [1, 3]


@pytest.mark.parametrize(
    ("overrides", "error"),
    [
        (["pseudo/labels=soft"], None),
        (["pseudo/labels=consistency", "pseudo.loss=gaussian_nll"], "have none"),
        (["pseudo.loss=weighted_l1"], "have none"),
        (["pseudo.labels.spread=true", "pseudo.labels.unchecked_spread=4", "pseudo.loss=weighted_l1"], None),
    ],
)
def test_label_configs_compose_and_a_loss_that_needs_a_spread_needs_labels_with_one(overrides, error):
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from mvsself.tasks.inputs import check_label_loss

    from support import CONF

    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    labels = instantiate(cfg.pseudo.labels)
    assert instantiate(cfg.pseudo.callback.labeler).labels == labels
    if error is None:
        check_label_loss(cfg, labels.spread)
        loss = instantiate(cfg.system.pseudo_supervised.loss)
        assert loss.kind == cfg.pseudo.loss and loss.needs_spread
    else:
        with pytest.raises(ValueError, match=error):
            check_label_loss(cfg, labels.spread)


def test_the_labels_check_is_on_by_default_and_chosen_from_the_command_line():
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from mvsself.recon import PhotometricCheck

    from support import CONF

    with initialize_config_dir(str(CONF), version_base="1.3"):
        default = compose("config")
        paper = compose("config", overrides=["pseudo/check=none"])
        checked = compose("config", overrides=["pseudo/check=photometric", "pseudo.check.tolerance=0.5"])
        lri = compose(
            "config", overrides=["pseudo/check=photometric", "pseudo.callback.labeler.inference.image_set=train"]
        )
        with pytest.raises(Exception, match="min_gap"):
            compose("config", overrides=["pseudo/check=photometric", "pseudo.check.min_gap=small"])
    assert instantiate(default.pseudo.callback.labeler).check == PhotometricCheck()
    assert paper.pseudo.check is None and instantiate(paper.pseudo.callback.labeler).check is None
    labeler = instantiate(checked.pseudo.callback.labeler)
    assert labeler.check == PhotometricCheck(tolerance=0.5) and labeler.check.image_set == "hr"
    assert instantiate(lri.pseudo.callback.labeler).check.image_set == "train"
    assert (
        _labeler(check=labeler.check, per_round={"check": {"tolerance": [0.5, 0.1]}}).for_round(2).check.tolerance
        == 0.1
    )


def test_the_labels_shift_is_on_by_default_and_set_from_the_command_line():
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from mvsself.recon import PhotometricShift

    from support import CONF

    with initialize_config_dir(str(CONF), version_base="1.3"):
        default = compose("config")
        paper = compose("config", overrides=["pseudo/shift=none"])
        chosen = compose("config", overrides=["pseudo/shift=photometric", "pseudo.shift.max_shift=2"])
        with pytest.raises(Exception, match="window"):
            compose("config", overrides=["pseudo/shift=photometric", "pseudo.shift.window=five"])
        # the shift matches the images the labels were inferred from, unless told otherwise
        lri = ["pseudo/shift=photometric", "pseudo.callback.labeler.inference.image_set=train"]
        from_training_images = compose("config", overrides=lri)
        told = compose("config", overrides=[*lri, "pseudo.shift.image_set=hr"])
    assert instantiate(default.pseudo.callback.labeler).shift == PhotometricShift()
    assert paper.pseudo.shift is None and instantiate(paper.pseudo.callback.labeler).shift is None
    labeler = instantiate(chosen.pseudo.callback.labeler)
    assert labeler.shift == PhotometricShift(max_shift=2.0)
    assert labeler.shift.image_set == "hr"
    assert instantiate(from_training_images.pseudo.callback.labeler).shift.image_set == "train"
    assert instantiate(told.pseudo.callback.labeler).shift.image_set == "hr"
    assert _labeler(shift=labeler.shift, per_round={"shift": {"steps": [8, 4]}}).for_round(2).shift.steps == 4
    with pytest.raises(ValueError, match="no shift"):
        _labeler(per_round={"shift": {"steps": [8]}})
