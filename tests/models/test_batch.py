"""Running the network for inference: eval mode, no autograd, the autocast choice, state restored."""

import pytest
import torch

from mvsself.models import CVPMVSNet
from mvsself.models.batch import inference_mode
from mvsself.models.cvp_mvsnet import native_bf16_autocast


def test_inference_mode_sets_and_restores_mode_and_autocast():
    net = CVPMVSNet(n_planes=8, conv_autocast="bfloat16").train()
    with inference_mode(net, "off"):
        assert not net.training and net.conv_autocast is None and not torch.is_grad_enabled()
    assert net.training and net.conv_autocast == "bfloat16" and torch.is_grad_enabled()
    with inference_mode(net, None):
        assert net.conv_autocast == "bfloat16"
    with pytest.raises(ValueError, match="got 'bf16'"), inference_mode(net, "bf16"):
        pass


def test_auto_autocast_is_bf16_only_on_cpus_with_native_units_and_gpus_that_support_it(monkeypatch):
    for supported, expected_gpu in ((True, "bfloat16"), (False, None)):
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda supported=supported: supported)
        assert native_bf16_autocast(torch.device("cuda", 0)) == expected_gpu
    assert native_bf16_autocast(torch.device("mps")) is None
    expected = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert native_bf16_autocast(torch.device("cpu")) == ("bfloat16" if expected else None)
    CVPMVSNet(conv_autocast="auto")  # accepted


def _scan_dataset(root, lights):
    from mvsself.data import MVSDataset, parse_dtu_training_scan

    return MVSDataset([parse_dtu_training_scan(root, 1, lights=lights)], n_src_views=2, lights=lights)


def test_given_view_features_give_the_same_depths_and_bad_ones_are_refused(batch_factory):
    torch.manual_seed(0)
    net = CVPMVSNet(n_planes=8).eval()
    b = batch_factory(V=3, H=48, W=64)
    args = (b["images"], b["intrinsics"], b["extrinsics"], b["depth_min"], b["depth_max"])
    with torch.no_grad():
        plain = net(*args)
        features = net.view_features(b["images"])
        given = net(*args, features=features)
        with pytest.raises(ValueError, match="features for 1 levels"):
            net(*args, features=features[:1])
        with pytest.raises(ValueError, match="level 0"):
            net(*args, features=[features[0][:2], features[1]])
    assert [len(level) for level in features] == [3, 3]
    assert torch.equal(given.depth, plain.depth) and torch.equal(given.confidence, plain.confidence)


def test_inference_computes_each_views_features_once_with_the_depths_of_plain_calls(tiny_synthetic):
    from mvsself.models.batch import FeatureCache, predict_sample, predict_views

    root, generator = tiny_synthetic
    dataset = _scan_dataset(root, [0])
    torch.manual_seed(0)
    net = CVPMVSNet(n_planes=8)
    counted = []
    original = net.view_features
    net.view_features = lambda images, n_levels=None: counted.append(images.shape[1]) or original(images, n_levels)
    indices = range(len(dataset))
    cached = [out.depth for _, out in predict_views(net, dataset, indices, n_levels=2, progress=False)]
    assert sum(counted) == generator.n_views  # every view once, though each is in 3 samples' batches
    plain = [out.depth for _, out in predict_views(net, dataset, indices, 2, progress=False, cache_bytes=0)]
    assert sum(counted) == generator.n_views  # cache_bytes=0: the network computes them itself
    for a, b in zip(cached, plain, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=0)
    # An entry only serves the identical image: the same view under another light is computed anew.
    cache = FeatureCache()
    with torch.no_grad():
        predict_sample(net.eval(), dataset[0], 2, cache)
        other_light = _scan_dataset(root, [1])[0]
        assert not torch.equal(other_light["images"][0], dataset[0]["images"][0])
        predict_sample(net, other_light, 2, cache)
    assert (cache.hits, cache.misses) == (0, 6)


def test_the_feature_cache_drops_the_least_recently_used_views_beyond_its_budget(tiny_synthetic):
    from mvsself.models.batch import FeatureCache, predict_sample

    root, _ = tiny_synthetic
    dataset = _scan_dataset(root, [0])
    net = CVPMVSNet(n_planes=8).eval()
    levels = net.view_features(dataset[0]["images"][None, :1], 2)
    one_view = sum(level[0].numel() * level[0].element_size() for level in levels)
    cache = FeatureCache(max_bytes=3 * one_view)
    with torch.no_grad():
        for i in range(len(dataset)):
            predict_sample(net, dataset[i], 2, cache)
    assert len(cache._entries) == 3 and cache._bytes == 3 * one_view
    assert cache.hits + cache.misses == 3 * len(dataset)


def test_the_feature_cache_takes_a_share_of_a_gpus_free_memory_and_one_gib_on_the_cpu(monkeypatch):
    from mvsself.models.batch import FEATURE_CACHE_BYTES, feature_cache_bytes

    assert feature_cache_bytes("cpu") == FEATURE_CACHE_BYTES == 1 << 30
    assert feature_cache_bytes("cuda:0", free_bytes=80 << 30) == 40 << 30  # half of what is free
    assert feature_cache_bytes(torch.device("cuda", 1), fraction=0.25, free_bytes=8 << 30) == 2 << 30
    # queried: the driver's free memory plus what PyTorch's allocator holds and does not use
    queried = []
    monkeypatch.setattr(torch.cuda, "mem_get_info", lambda d: queried.append(d) or (10 << 30, 80 << 30))
    monkeypatch.setattr(torch.cuda, "memory_reserved", lambda d: 6 << 30)
    monkeypatch.setattr(torch.cuda, "memory_allocated", lambda d: 4 << 30)
    assert feature_cache_bytes("cuda:0") == 6 << 30 and queried == [torch.device("cuda:0")]
    with pytest.raises(ValueError, match="fraction"):
        feature_cache_bytes("cuda:0", fraction=2, free_bytes=1)


def test_inference_loads_images_in_workers_pinned_for_a_gpu_with_the_same_depths(tiny_synthetic):
    from mvsself.models.batch import inference_loader, loader_workers, predict_views

    assert loader_workers("cpu", cpus=16) == 0  # the CPU's cores run the network
    assert [loader_workers("cuda:0", cpus=c) for c in (1, 2, 3, 16)] == [0, 1, 2, 4]
    root, generator = tiny_synthetic
    dataset = _scan_dataset(root, [0])
    assert inference_loader(dataset, [0], "cuda:0", 0).pin_memory
    assert (
        not inference_loader(dataset, [0], "cpu").pin_memory and inference_loader(dataset, [0], "cpu").num_workers == 0
    )
    torch.manual_seed(0)
    net = CVPMVSNet(n_planes=8)
    counted = []
    original = net.view_features
    net.view_features = lambda images, n_levels=None: counted.append(images.shape[1]) or original(images, n_levels)
    indices = [5, 0, 3, 1, 2, 4, 6, 7]  # any order: the loader keeps it
    runs = {}
    for workers in (0, 2):
        counted.clear()
        runs[workers] = list(predict_views(net, dataset, indices, 2, progress=False, num_workers=workers))
        assert sum(counted) == generator.n_views  # the cache works across the workers' samples
    for (a, out_a), (b, out_b) in zip(runs[0], runs[2], strict=True):
        assert a["view_ids"].tolist() == b["view_ids"].tolist() and torch.equal(a["images"], b["images"])
        assert torch.equal(out_a.depth, out_b.depth) and torch.equal(out_a.confidence, out_b.confidence)
    assert [int(s["view_ids"][0]) for s, _ in runs[2]] == indices


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_gpu_inference_with_pinned_workers_gives_the_depths_of_the_main_thread(tiny_synthetic):
    from mvsself.models.batch import FEATURE_CACHE_FRACTION, feature_cache_bytes, predict_views

    root, _ = tiny_synthetic
    dataset = _scan_dataset(root, [0])
    torch.manual_seed(0)
    net = CVPMVSNet(n_planes=8).cuda()
    free, _ = torch.cuda.mem_get_info()
    assert 0 < feature_cache_bytes("cuda") <= FEATURE_CACHE_FRACTION * (free + torch.cuda.memory_reserved()) + 1
    indices = range(len(dataset))
    plain = [out.depth.cpu() for _, out in predict_views(net, dataset, indices, 2, progress=False, num_workers=0)]
    loaded = list(predict_views(net, dataset, indices, 2, progress=False, num_workers=2))
    assert all(s["images"].is_pinned() for s, _ in loaded)
    for a, (_, b) in zip(plain, loaded, strict=True):
        assert torch.equal(a, b.depth.cpu())
