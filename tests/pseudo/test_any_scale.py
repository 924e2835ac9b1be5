"""Lengths in depth intervals follow the data's units: the same scene in units 1000 times smaller gets the same
pseudo labels (shifted and checked by the photographs alike), 1000 times larger (structure from motion has no
unit: an imported reconstruction may be in any)."""

import dataclasses
import shutil

import numpy as np
import pytest

from mvsself.io import read_cam_file, read_pfm, write_cam_file, write_pfm
from mvsself.params import scene_interval
from mvsself.pseudo import Fusion, Inference, MeshLabels, PseudoLabeler
from mvsself.recon import ConsistencyFilter, PhotometricCheck, PhotometricShift, PoissonSurface

from support import OracleNet, tiny_datamodule

SCALE = 1000.0
# Of a pixel labelled in both worlds: |label_scaled / SCALE - label| <= RTOL * label, and the same for its spread
# (a difference of depths: its rounding is the depth's). Float32 rounding in the re-projection, Poisson's solve and
# the ray casting is relative, so it scales with the scene, and Poisson's parameters are relative to the samples'
# bounding cube; measured: 4.8e-5 at most. A pixel may be labelled in one world only where a depth sits on a
# threshold (an agreement test, a voxel's or octree cell's side, the mesh's edge): at most LABELLED_DIFFER of all
# pixels (measured: 1 pixel of 24576).
RTOL = 2e-4
LABELLED_DIFFER = 1e-3


def _world(tiny_synthetic, dest, scale: float):
    """The tiny synthetic data copied to ``dest`` with every length times ``scale``: the cameras' translations and
    depth ranges, and the ground-truth depths (the oracle network's). Both worlds' cam files are rewritten, so the
    two differ in the scale alone."""
    root, generator = tiny_synthetic
    shutil.copytree(root, dest)
    for path in sorted((dest / "Cameras").rglob("*_cam.txt")):
        camera = read_cam_file(path)
        cam_T_world = camera.cam_T_world.copy()
        cam_T_world[:3, 3] *= scale
        depth_max = None if camera.depth_max_file is None else camera.depth_max_file * scale
        scaled = dataclasses.replace(
            camera,
            cam_T_world=cam_T_world,
            depth_min=camera.depth_min * scale,
            depth_interval=camera.depth_interval * scale,
            depth_max_file=depth_max,
        )
        write_cam_file(path, scaled)
    for path in sorted((dest / "Depths").rglob("*.pfm")):
        write_pfm(path, (read_pfm(path) * np.float32(scale)).astype(np.float32))
    return tiny_datamodule((dest, generator))


def _labeler() -> PseudoLabeler:
    """Every length of the round in depth intervals (the synthetic data's: 3.3 units)."""
    return PseudoLabeler(
        inference=Inference(image_set="train", n_src_views=2),
        consistency=ConsistencyFilter(r_max=0.3, n_min=1, n_neighbors=4, average=True, unit="interval"),
        fusion=Fusion(knn=12, voxel_size=0.3, unit="interval"),
        surface=PoissonSurface(
            depth=7, density_quantile=0.02, min_points=100, n_threads=1, max_distance=2.0, unit="interval"
        ),
        labels=MeshLabels(spread=True, unchecked_spread=0.5, unit="interval"),
        label_thresholds=(0.5, 2.0),
        label_thresholds_unit="interval",
        shift=PhotometricShift(max_shift=1.0, steps=4, image_set="train"),
        check=PhotometricCheck(image_set="hr"),
    )


def test_a_scene_1000_times_larger_gets_the_labels_1000_times_larger(tiny_synthetic, tmp_path):
    rounds = {}
    for name, scale in (("as_is", 1.0), ("scaled", SCALE)):
        dm = _world(tiny_synthetic, tmp_path / name, scale)
        scene = dm.scenes("train")[0]
        result = _labeler().run(OracleNet(scene), dm, tmp_path / f"{name}_round", progress=False)
        rounds[name] = (scene, result)
    (scene, small), (big_scene, big) = rounds["as_is"], rounds["scaled"]
    assert scene_interval(v.camera for v in big_scene.views.values()) == pytest.approx(
        SCALE * scene_interval(v.camera for v in scene.views.values())
    )
    # the metrics in intervals and shares are the same numbers; those in scene units 1000 times larger
    # good labels, not empty ones (the photometric check drops a fifth of the oracle's mesh labels at these 128x96
    # images: their worst, 2.7 units off on average against the kept ones' 0.6, and some good ones with them)
    assert small.metrics["coverage"] > 0.5 and small.metrics["within_2"] > 0.95
    for key in ("kept_fraction", "coverage", "within_0.5", "within_2"):
        assert big.metrics[key] == pytest.approx(small.metrics[key], abs=LABELLED_DIFFER), key
    assert big.metrics["points"] == pytest.approx(small.metrics["points"], rel=LABELLED_DIFFER)
    assert big.metrics["abs_err"] == pytest.approx(SCALE * small.metrics["abs_err"], rel=0.01)
    assert big.metrics["shift_mean"] == pytest.approx(SCALE * small.metrics["shift_mean"], rel=1e-3, abs=1e-3)
    differ = pixels = 0
    for v in sorted(scene.pairs):
        label, scaled, spread, scaled_spread = (
            read_pfm(labels / scene.name / f"{v:08d}{suffix}.pfm")
            for suffix in ("", "_spread")
            for labels in (small.labels_dir, big.labels_dir)
        )
        both = (label > 0) & (scaled > 0)
        differ, pixels = differ + int(((label > 0) != (scaled > 0)).sum()), pixels + label.size
        assert both.mean() > 0.4
        tolerance = RTOL * label[both]
        np.testing.assert_array_less(np.abs(scaled[both] / SCALE - label[both]), tolerance)
        np.testing.assert_array_less(np.abs(scaled_spread[both] / SCALE - spread[both]), tolerance)
    assert differ / pixels <= LABELLED_DIFFER


def test_a_length_in_intervals_is_resolved_per_scene_before_it_is_used():
    check = ConsistencyFilter(r_max=0.5, unit="interval")
    assert check.for_scene(4.0) == ConsistencyFilter(r_max=2.0)  # in scene units, a filter like any other
    assert ConsistencyFilter(r_max=0.01, relative=True).for_scene(4.0).r_max == 0.01  # relative: unchanged
    with pytest.raises(ValueError, match="for_scene"):  # never checked in intervals as if they were scene units
        check.consistent_views(*[np.zeros(0)] * 6)
    with pytest.raises(ValueError, match="relative: false"):
        ConsistencyFilter(r_max=0.01, relative=True, unit="interval")
    surface = PoissonSurface(max_distance=2.0, unit="interval").for_scene(2.5)
    assert (surface.max_distance, surface.unit) == (5.0, "scene")
    assert Fusion(voxel_size=0.5, unit="interval").for_scene(0.2) == Fusion(voxel_size=0.1)
    assert MeshLabels(spread=True, unchecked_spread=1.0, unit="interval").for_scene(3.0).unchecked_spread == 3.0
    with pytest.raises(ValueError, match="fusion unit must be one of"):
        Fusion(unit="mm")
