"""Running a network on a batch of :class:`~mvsself.types.MVSSample` dicts."""

from __future__ import annotations

import contextlib
from collections import OrderedDict
from collections.abc import Iterable, Iterator

import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, Subset
from tqdm import tqdm

from mvsself.dist import cpus_per_rank
from mvsself.models.cvp_mvsnet import CVPMVSNetOutput, check_conv_autocast


def forward_batch(
    net: nn.Module, batch: dict, n_levels: int | None = None, features: list[list[Tensor]] | None = None
) -> CVPMVSNetOutput:
    """``net(images, intrinsics, extrinsics, depth_min, depth_max)`` with the batch's tensors (and the
    views' precomputed ``features``, where given)."""
    given = {} if features is None else {"features": features}
    return net(
        batch["images"],
        batch["intrinsics"],
        batch["extrinsics"],
        batch["depth_min"],
        batch["depth_max"],
        n_levels=n_levels,
        **given,
    )


@contextlib.contextmanager
def inference_mode(net: nn.Module, autocast: str | None = None) -> Iterator[None]:
    """``net`` in eval mode without autograd inside the block, with ``conv_autocast=autocast``
    (``None``: its own setting; ``"off"``: fp32); the previous state comes back afterwards."""
    if autocast != "off":
        check_conv_autocast(autocast)
    was_training, previous = net.training, getattr(net, "conv_autocast", None)
    net.eval()
    if autocast is not None and hasattr(net, "conv_autocast"):
        net.conv_autocast = None if autocast == "off" else autocast
    try:
        with torch.no_grad():
            yield
    finally:
        net.train(was_training)
        if hasattr(net, "conv_autocast"):
            net.conv_autocast = previous


# Of a scan's views' features (16 channels: 4 MB a view at 256x192 with 3 levels, 164 MB at 1600x1200 with 5),
# inference on the CPU keeps this much.
FEATURE_CACHE_BYTES = 1 << 30
# On CUDA, this share of the memory free when inference starts: a forward at 1600x1200 with 5 levels and 4
# sources peaks at about 4 GB (docs/results.md, fp32 on the CPU), so half of a 16 GB card's free memory leaves
# room for it, and an 80 GB card caches a whole 49-view DTU scan (8 GB at 1600x1200).
FEATURE_CACHE_FRACTION = 0.5
# Image-loading worker processes of inference on CUDA, at most (each holds two samples in flight: 230 MB at
# 1600x1200 with 4 sources); on the CPU none, the main process loads (the cores are busy with the network).
MAX_LOADER_WORKERS = 4


def feature_cache_bytes(
    device: torch.device | str, fraction: float = FEATURE_CACHE_FRACTION, free_bytes: int | None = None
) -> int:
    """The :class:`FeatureCache` budget of inference on ``device``: on CUDA ``fraction`` of its free memory
    (``free_bytes``, else ``torch.cuda.mem_get_info``'s plus what PyTorch's allocator holds unused), elsewhere
    :data:`FEATURE_CACHE_BYTES`."""
    device = torch.device(device)
    if device.type != "cuda":
        return FEATURE_CACHE_BYTES
    if not 0 <= fraction <= 1:
        raise ValueError(f"fraction must be in [0, 1], got {fraction}")
    if free_bytes is None:
        free, _ = torch.cuda.mem_get_info(device)
        free_bytes = free + torch.cuda.memory_reserved(device) - torch.cuda.memory_allocated(device)
    return max(int(fraction * free_bytes), 0)


def loader_workers(device: torch.device | str, cpus: int | None = None) -> int:
    """Image-loading workers of inference on ``device``: 0 on the CPU; on a GPU this process's share of the
    node's cores (``cpus``, default :func:`~mvsself.dist.cpus_per_rank`) less one for itself, at most
    :data:`MAX_LOADER_WORKERS`."""
    if torch.device(device).type == "cpu":
        return 0
    cpus = cpus_per_rank() if cpus is None else cpus
    return max(0, min(MAX_LOADER_WORKERS, cpus - 1))


def inference_loader(
    dataset: Dataset, indices: Iterable[int], device: torch.device | str, num_workers: int | None = None
) -> DataLoader:
    """The samples ``indices`` of ``dataset`` in order, one at a time, as ``dataset[i]`` gives them, loaded by
    ``num_workers`` processes (``None``: :func:`loader_workers`) into pinned memory when ``device`` is CUDA."""
    device = torch.device(device)
    workers = loader_workers(device) if num_workers is None else int(num_workers)
    if workers < 0:
        raise ValueError(f"num_workers must be >= 0 or null, got {workers}")
    return DataLoader(
        Subset(dataset, list(indices)),
        batch_size=None,  # no collation: each item is one sample, exactly as the dataset returns it
        shuffle=False,
        num_workers=workers,
        pin_memory=device.type == "cuda",
    )


class FeatureCache:
    """Each view's 2D features, computed once and reused by every sample that shows the view.

    In a scan's inference a view is the reference of one sample and a source of about ``N`` more;
    the 2D CNN is a third of a view's time at 2 sources, more at 4. Entries are keyed by scene and
    view and hit only for an identical image (another light or size is another entry); the least
    recently used go once the features held pass ``max_bytes``.
    """

    def __init__(self, max_bytes: int = FEATURE_CACHE_BYTES) -> None:
        self.max_bytes = int(max_bytes)
        self._entries: OrderedDict[tuple[str, int], tuple[Tensor, list[Tensor], int]] = OrderedDict()
        self._bytes = 0
        self.hits = self.misses = 0

    def features(self, net: nn.Module, batch: dict, n_levels: int | None) -> list[list[Tensor]]:
        """Per level, per view of ``batch`` (one sample), the features ``net.view_features`` gives."""
        images, scene = batch["images"][0], batch["scene"][0]
        views = [int(v) for v in batch["view_ids"][0]]
        found: dict[int, list[Tensor]] = {}
        for j, view in enumerate(views):
            entry = self._entries.get((scene, view))
            if entry is not None and torch.equal(entry[0], images[j]):  # False for another size too
                self._entries.move_to_end((scene, view))
                found[j] = entry[1]
        missing = [j for j in range(len(views)) if j not in found]
        self.hits += len(found)
        self.misses += len(missing)
        if missing:
            computed = net.view_features(images[missing].unsqueeze(0), n_levels)
            for k, j in enumerate(missing):
                found[j] = [level[k] for level in computed]
                self._store((scene, views[j]), images[j], found[j])
        return [[found[j][level] for j in range(len(views))] for level in range(len(found[0]))]

    def _store(self, key: tuple[str, int], image: Tensor, feats: list[Tensor]) -> None:
        size = sum(f.numel() * f.element_size() for f in feats)
        if key in self._entries:
            self._bytes -= self._entries.pop(key)[2]
        self._entries[key] = (image, feats, size)
        self._bytes += size
        while self._bytes > self.max_bytes and len(self._entries) > 1:
            self._bytes -= self._entries.popitem(last=False)[1][2]


def predict_sample(
    net: nn.Module, sample: dict, n_levels: int | None = None, cache: FeatureCache | None = None
) -> CVPMVSNetOutput:
    """The network on one :class:`~mvsself.types.MVSSample` (no batch dimension), on the network's
    device; with ``cache``, each view's features come from it (computed there once)."""
    device = next(net.parameters()).device
    # non_blocking: a copy from pinned memory (inference_loader's on CUDA) overlaps; elsewhere it is synchronous
    batch = {
        k: v.unsqueeze(0).to(device, non_blocking=True) if isinstance(v, Tensor) else [v] for k, v in sample.items()
    }
    if cache is None or not hasattr(net, "view_features"):
        return forward_batch(net, batch, n_levels)
    return forward_batch(net, batch, n_levels, cache.features(net, batch, n_levels))


def predict_views(
    net: nn.Module,
    dataset,
    indices: Iterable[int],
    n_levels: int | None = None,
    autocast: str | None = None,
    progress: bool = True,
    desc: str = "predict",
    cache_bytes: int | None = None,
    num_workers: int | None = None,
) -> Iterator[tuple[dict, CVPMVSNetOutput]]:
    """``(sample, output)`` for the samples ``indices`` of ``dataset``, in order, with ``net`` in
    :func:`inference_mode`: the one inference loop of evaluation and of the pseudo labels. Each
    view's features are computed once while they fit ``cache_bytes`` (``None``: :func:`feature_cache_bytes`
    of the network's device; 0: every sample its own). The samples are loaded by :func:`inference_loader`
    (``num_workers`` processes, ``None``: :func:`loader_workers`), the depths the same as without workers."""
    indices = list(indices)
    device = next(net.parameters()).device
    cache_bytes = feature_cache_bytes(device) if cache_bytes is None else cache_bytes
    cache = FeatureCache(cache_bytes) if cache_bytes > 0 else None
    loader = inference_loader(dataset, indices, device, num_workers)
    with inference_mode(net, autocast):
        for sample in tqdm(loader, total=len(indices), desc=desc, disable=not progress, leave=False):
            yield sample, predict_sample(net, sample, n_levels, cache)
