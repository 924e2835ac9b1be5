"""The synthesis loss on a textured fronto-parallel plane with an analytic answer."""

from types import SimpleNamespace

import pytest
import torch

from mvsself.geometry.warping import project_depth_hypotheses, relative_pose, sample_source
from mvsself.losses import SynthesisLoss
from mvsself.losses.perceptual import VGGPerceptual, vgg16_features
from mvsself.losses.photometric import smoothness
from mvsself.losses.synthesis import synthesize

H, W, F, Z0 = 48, 64, 60.0, 500.0
WEIGHTS = {"gradient": 1.0, "ssim": 1.0, "perceptual": 0.0, "smoothness": 0.1}


def _K():
    return torch.tensor([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]], dtype=torch.float64)


def _camera(center_x: float):
    E = torch.eye(4, dtype=torch.float64)
    E[0, 3] = -center_x
    return E


def _render_plane(center_x: float) -> torch.Tensor:
    """The plane z = Z0 with a smooth colour texture, seen by a camera at (center_x, 0, 0)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    K = _K()
    X = center_x + (u - K[0, 2]) / F * Z0
    Y = (v - K[1, 2]) / F * Z0
    return torch.stack([0.5 + 0.3 * torch.sin(X / 23.0 + c) * torch.cos(Y / 17.0 - c) for c in (0.0, 1.0, 2.0)])


def _scene(baseline=40.0, n_planes=9, true_index=4):
    images = torch.stack([_render_plane(0.0), _render_plane(baseline)])[None]  # (1, 2, 3, H, W)
    K = _K().expand(1, 2, 3, 3)
    E = torch.stack([_camera(0.0), _camera(baseline)])[None]
    planes = Z0 + 25.0 * (torch.arange(n_planes, dtype=torch.float64) - true_index)
    hypotheses = planes.view(1, -1, 1, 1).expand(1, n_planes, H, W)
    return images, K, E, hypotheses


def _one_hot(index, n_planes=9):
    prob = torch.zeros(1, n_planes, H, W, dtype=torch.float64)
    prob[:, index] = 1
    return prob


def _output(images, K, E, hypotheses, prob):
    depth = (prob * hypotheses).sum(1)
    return SimpleNamespace(
        depths=[depth], images=[images], intrinsics=[K], hypotheses=[hypotheses], prob_volumes=[prob]
    )


def test_one_hot_probability_at_the_true_depth_is_the_plain_warp():
    images, K, E, hyp = _scene()
    synthesized, valid = synthesize(images, K, E, hyp, _one_hot(4))
    uv, _ = project_depth_hypotheses(
        torch.full((1, 1, H, W), Z0, dtype=torch.float64), K[:, 0], K[:, 1], relative_pose(E[:, 0], E[:, 1])
    )
    plain = sample_source(images[:, 1], uv)[:, :, 0]
    assert torch.allclose(synthesized[:, 0], plain, atol=1e-12)
    # and it reproduces the reference image where the source sees the plane: the source sits
    # b = 40 to the right, so the plane shifts left by f b / z = 4.8 px and the first columns are unseen
    assert valid[0, 0, :, 5:].all() and not valid[0, 0, :, :4].any()
    error = (synthesized[0, 0] - images[0, 0]).abs()[:, valid[0, 0]]
    assert error.max() < 0.01


def test_depth_warping_matches_probability_synthesis_for_a_certain_network():
    images, K, E, hyp = _scene()
    by_prob, _ = synthesize(images, K, E, hyp, _one_hot(4))
    by_depth, _ = synthesize(images, K, E, torch.full((1, 1, H, W), Z0, dtype=torch.float64))
    assert torch.allclose(by_prob, by_depth, atol=1e-12)


def test_loss_is_lowest_at_the_true_depth():
    images, K, E, hyp = _scene()
    loss = SynthesisLoss(WEIGHTS)
    losses = {i: loss(_output(images, K, E, hyp, _one_hot(i)), E)["total"].item() for i in range(9)}
    assert min(losses, key=losses.get) == 4
    assert losses[4] < 0.5 * min(v for i, v in losses.items() if i != 4)


def test_terms_vanish_for_identical_views():
    images, K, E, hyp = _scene(baseline=0.0)
    prob = torch.softmax(torch.randn(1, 9, H, W, dtype=torch.float64), dim=1)  # any probabilities
    out = SynthesisLoss(WEIGHTS)(_output(images, K, E, hyp, prob), E)
    assert out["gradient"].item() < 1e-12 and out["ssim"].item() < 1e-12
    assert smoothness(torch.full((1, H, W), Z0, dtype=torch.float64), images[:, 0]).item() == 0


def test_smoothness_is_edge_aware():
    image = torch.zeros(1, 3, H, W, dtype=torch.float64)
    image[..., W // 2 :] = 1.0  # an image edge
    depth = torch.full((1, H, W), 500.0, dtype=torch.float64)
    depth[..., W // 2 :] = 600.0  # a depth edge at the image edge costs little ...
    at_edge = smoothness(depth, image)
    shifted = torch.roll(depth, 10, dims=-1)  # ... elsewhere it costs more
    assert at_edge < 0.5 * smoothness(shifted, image)


def test_best_k_ignores_the_occluded_source():
    images, K, E, hyp = _scene()
    images = torch.cat([images, images[:, 1:]], dim=1)
    E = torch.cat([E, E[:, 1:]], dim=1)
    K = K[:, :1].expand(1, 3, 3, 3)
    images[:, 2] = torch.rand_like(images[:, 2])  # a source that sees something else entirely
    out = _output(images, K, E, hyp, _one_hot(4))
    all_views = SynthesisLoss(WEIGHTS)(out, E)["total"]
    best_one = SynthesisLoss(WEIGHTS, best_k=1)(out, E)["total"]
    assert best_one < 0.3 * all_views


def test_missing_vgg_weights_fail_at_start_up(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"loss\.vgg_weights="):
        SynthesisLoss({**WEIGHTS, "perceptual": 0.1}, vgg_weights=tmp_path / "vgg16.pth")
    with pytest.raises(FileNotFoundError, match=r"loss\.weights\.perceptual=0"):
        SynthesisLoss({**WEIGHTS, "perceptual": 0.1})


def test_perceptual_term_with_a_local_torchvision_format_file(tmp_path):
    torch.manual_seed(0)
    features = vgg16_features(30)
    torch.save(
        {f"features.{k}": v for k, v in features.state_dict().items()} | {"classifier.0.weight": torch.zeros(1)},
        tmp_path / "vgg16.pth",
    )
    vgg = VGGPerceptual(tmp_path / "vgg16.pth")
    assert [o.shape[1] for o in vgg(torch.rand(1, 3, 32, 32))] == [64, 128, 256, 512]
    images, K, E, hyp = _scene(baseline=0.0)
    loss = SynthesisLoss({**WEIGHTS, "perceptual": 1.0}, vgg_weights=tmp_path / "vgg16.pth")
    out = loss(_output(images.float(), K.float(), E.float(), hyp.float(), _one_hot(4).float()), E.float())
    assert out["perceptual"].item() < 1e-6
    assert not any(p.requires_grad for p in loss.vgg.parameters())
    torch.save({"nothing": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="not a torchvision VGG16 state dict"):
        VGGPerceptual(tmp_path / "bad.pth")


def test_bad_loss_options():
    with pytest.raises(ValueError, match="must name exactly"):
        SynthesisLoss({"gradient": 1.0})
    with pytest.raises(ValueError, match="synthesis must be"):
        SynthesisLoss(WEIGHTS, synthesis="magic")


def test_every_pixel_selected_is_the_plain_loss_and_a_selection_counts_only_its_pixels():
    images, K, E, hyp = _scene()
    prob = _one_hot(4).clone()
    prob[..., : W // 2] = _one_hot(0)[..., : W // 2]  # wrong (100 in front of the plane) on the left half
    out = _output(images, K, E, hyp, prob)
    loss = SynthesisLoss(WEIGHTS)
    plain = loss(out, E)
    everything = loss(out, E, [torch.ones(1, H, W, dtype=torch.bool)])
    assert all(torch.equal(plain[k], everything[k]) for k in plain)
    right = torch.zeros(1, H, W, dtype=torch.bool)
    right[..., W // 2 + 2 :] = True  # right of the depth step, which the smoothness term also skips then
    selected = loss(out, E, [right])
    correct = loss(_output(images, K, E, hyp, _one_hot(4)), E, [right])
    assert selected["gradient"] < 0.2 * plain["gradient"] and selected["ssim"] < 0.2 * plain["ssim"]
    assert torch.allclose(selected["total"], correct["total"], atol=1e-12)  # the left half does not count
    assert selected["valid_fraction"] <= right.double().mean()


def test_smoothness_over_selected_pixels_counts_the_pairs_inside_them():
    image = torch.zeros(1, 3, H, W, dtype=torch.float64)
    depth = torch.full((1, H, W), 500.0, dtype=torch.float64)
    depth[..., W // 2 :] = 600.0  # a step between columns W/2 - 1 and W/2
    everything = torch.ones(1, H, W, dtype=torch.bool)
    assert torch.equal(smoothness(depth, image, everything), smoothness(depth, image))
    apart = everything.clone()
    apart[..., W // 2] = False  # no selected pair straddles the step
    assert smoothness(depth, image, apart) == 0 and smoothness(depth, image) > 0
