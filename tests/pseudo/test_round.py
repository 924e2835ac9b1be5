"""A pseudo-label round over files: known answers from an oracle network, resume, skipped scenes."""

import json
from pathlib import Path

import numpy as np
import pytest

from mvsself.io import read_pfm
from mvsself.pseudo import Fusion, Inference, PseudoLabeler, stages
from mvsself.pseudo import labeler as labeler_module
from mvsself.recon import ConsistencyFilter, PoissonSurface

from support import OracleNet, tiny_datamodule


def _labeler(**overrides):
    parts = dict(
        inference=Inference(image_set="train", n_src_views=2),
        consistency=ConsistencyFilter(r_max=1.0, n_min=1, n_neighbors=4),
        fusion=Fusion(knn=12),
        surface=PoissonSurface(depth=7, density_quantile=0.02, min_points=100, n_threads=1),  # reproducible
    )
    parts.update(overrides)
    return PseudoLabeler(**parts)


def test_oracle_depths_give_accurate_dense_labels(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    result = _labeler().run(OracleNet(scene), dm, tmp_path / "round1", progress=False)
    m = result.metrics
    assert m["kept_fraction"] > 0.5
    assert m["coverage"] > 0.8
    # Poisson at octree depth 7 of a ~600-unit scene seen in 64x48 images: close, smoothed at edges
    assert m["within_2"] > 0.85 and m["within_8"] > 0.95
    label = read_pfm(result.labels_dir / scene.name / "00000000.pfm")
    assert label.shape == (48, 64) and np.isfinite(label).all()
    for stage in ("infer", "filter", "fuse", "surface", "labels"):
        assert (tmp_path / "round1" / stage / "manifest.json").is_file()


def test_without_mlf_labels_are_the_filtered_depths(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    result = _labeler(surface=None).run(OracleNet(scene), dm, tmp_path / "r", progress=False)
    assert result.metrics["abs_err"] < 1e-3  # exact ground truth, filtered
    assert result.metrics["coverage"] == pytest.approx(result.metrics["kept_fraction"])
    unfiltered = _labeler(surface=None, consistency=None).run(
        OracleNet(scene, noise=0), dm, tmp_path / "u", progress=False
    )
    assert unfiltered.metrics["kept_fraction"] > result.metrics["kept_fraction"]


def test_killed_round_resumes_without_redoing_finished_stages(tiny_synthetic, tmp_path, monkeypatch):
    dm = tiny_datamodule(tiny_synthetic)
    net = OracleNet(dm.scenes("train")[0])
    real_label_scene = labeler_module.label_scene

    def killed(*args, **kwargs):
        raise KeyboardInterrupt("killed while rendering")

    monkeypatch.setattr(labeler_module, "label_scene", killed)
    with pytest.raises(KeyboardInterrupt):
        _labeler().run(net, dm, tmp_path / "round1", progress=False)
    finished = {p: p.stat().st_mtime_ns for p in (tmp_path / "round1").rglob("*") if p.is_file()}
    assert (tmp_path / "round1" / "surface" / "manifest.json") in finished

    def must_not_run(*args, **kwargs):
        raise AssertionError("a finished stage ran again")

    for name in ("infer_depths", "filter_depths", "fuse_scene", "surface_scene"):
        monkeypatch.setattr(labeler_module, name, must_not_run)
    monkeypatch.setattr(labeler_module, "label_scene", real_label_scene)
    result = _labeler().run(net, dm, tmp_path / "round1", progress=False)
    assert result.metrics["coverage"] > 0.8
    for path, mtime in finished.items():
        if "labels" not in path.parts:
            assert path.stat().st_mtime_ns == mtime, path


def test_changed_parameters_redo_that_stage_and_the_ones_after(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    net = OracleNet(dm.scenes("train")[0])
    _labeler().run(net, dm, tmp_path / "r", progress=False)
    infer_manifest = (tmp_path / "r" / "infer" / "manifest.json").stat().st_mtime_ns
    surface_before = (tmp_path / "r" / "surface" / "manifest.json").read_text()
    _labeler(consistency=ConsistencyFilter(r_max=2.0, n_min=1, n_neighbors=4)).run(
        net, dm, tmp_path / "r", progress=False
    )
    assert (tmp_path / "r" / "infer" / "manifest.json").stat().st_mtime_ns == infer_manifest
    assert (tmp_path / "r" / "surface" / "manifest.json").read_text() != surface_before


def test_a_scene_with_nothing_left_keeps_its_previous_labels(tiny_synthetic, tmp_path, caplog):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    good = _labeler().run(OracleNet(scene), dm, tmp_path / "round1", progress=False)
    # every depth off by a different amount per view: nothing is consistent, no points, no surface
    wrong = _labeler(consistency=ConsistencyFilter(r_max=0.01, n_min=3, n_neighbors=4))
    noisy = OracleNet(scene)
    for i, (T, depth) in enumerate(noisy.views):
        noisy.views[i] = (T, np.where(depth > 0, depth + 7.0 * i, 0).astype(np.float32))
    with caplog.at_level("WARNING"):
        result = wrong.run(noisy, dm, tmp_path / "round2", previous_labels=good.labels_dir, progress=False)
    assert "no surface" in caplog.text
    assert result.metrics["coverage"] == pytest.approx(good.metrics["coverage"])
    np.testing.assert_array_equal(
        read_pfm(result.labels_dir / scene.name / "00000003.pfm"),
        read_pfm(good.labels_dir / scene.name / "00000003.pfm"),
    )
    first = wrong.run(noisy, dm, tmp_path / "round_first", progress=False)
    assert first.metrics["coverage"] == 0.0  # no previous labels: none at all, never invented ones


def test_stage_functions_are_exported():
    assert callable(stages.infer_depths) and callable(stages.label_scene)


def test_non_finite_network_depths_stop_the_round_before_any_label(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    net = OracleNet(dm.scenes("train")[0])
    net.views[2] = (net.views[2][0], np.full_like(net.views[2][1], np.nan))
    with pytest.raises(FloatingPointError, match="non-finite depths"):
        _labeler().run(net, dm, tmp_path / "r", progress=False)
    assert not (tmp_path / "r" / "labels").exists()


def _label_files(round_dir):
    """The label files a round leaves (not its manifest; not temporary files, which nothing reads)."""
    return {
        p.relative_to(round_dir): p.read_bytes()
        for p in sorted((round_dir / "labels").rglob("*.pfm"))
        if not p.name.startswith(".")
    }


def test_a_round_killed_at_any_write_resumes_to_the_same_labels(tiny_synthetic, tmp_path, monkeypatch):
    """Kill the round at the rename of its k-th file (the file's bytes written, not yet in place,
    as a SIGKILL leaves it), for a k in every stage; the rerun keeps every finished file untouched
    and ends with the labels of an uninterrupted round, byte for byte."""
    import os

    dm = tiny_datamodule(tiny_synthetic)
    net = OracleNet(dm.scenes("train")[0])
    real_replace = os.replace
    renamed: list = []

    def counting(src, dst, *args, **kwargs):
        renamed.append(Path(dst))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", counting)
    clean_dir = tmp_path / "clean"
    _labeler().run(net, dm, clean_dir, progress=False)
    clean = _label_files(clean_dir)
    stage_of = [p.relative_to(clean_dir).parts[0] for p in renamed if clean_dir in p.parents]
    # the first write of every stage and one in the middle of each
    kill_points = sorted({i for s in set(stage_of) for i in (stage_of.index(s), _middle(stage_of, s))})
    assert {stage_of[i] for i in kill_points} == {"infer", "filter", "fuse", "surface", "labels"}

    for k in kill_points:
        round_dir = tmp_path / f"killed{k}"
        calls = []

        def killing(src, dst, *args, calls=calls, k=k, **kwargs):
            calls.append(dst)
            if len(calls) == k + 1:
                raise KeyboardInterrupt(f"killed before renaming {dst}")
            return real_replace(src, dst, *args, **kwargs)

        monkeypatch.setattr(os, "replace", killing)
        with pytest.raises(KeyboardInterrupt):
            _labeler().run(net, dm, round_dir, progress=False)
        torn = Path(calls[-1])
        (torn.parent / f".{torn.name}.killed.tmp").write_bytes(b"torn")  # what a SIGKILL leaves behind
        before = {p: p.stat().st_mtime_ns for p in round_dir.rglob("*") if p.is_file() and p.name != "manifest.json"}

        monkeypatch.setattr(os, "replace", real_replace)
        _labeler().run(net, dm, round_dir, progress=False)
        for path, mtime in before.items():
            assert not path.exists() or path.stat().st_mtime_ns == mtime, (
                f"kill at {k} ({stage_of[k]}): {path} rewritten"
            )
        resumed = _label_files(round_dir)
        assert resumed.keys() == clean.keys(), f"kill at {k} ({stage_of[k]})"
        assert all(resumed[p] == clean[p] for p in clean), f"kill at {k} ({stage_of[k]}): other labels"


def _middle(stage_of: list, stage: str) -> int:
    where = [i for i, s in enumerate(stage_of) if s == stage]
    return where[len(where) // 2]


def test_averaged_and_unique_fusion_round_gives_exact_labels_and_resumes_to_the_same_files(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    fusing = ConsistencyFilter(r_max=1.0, n_min=1, n_neighbors=None, average=True, unique=True)
    result = _labeler(surface=None, consistency=fusing).run(OracleNet(scene), dm, tmp_path / "r", progress=False)
    # the averaged re-projections of exact depths are bilinear reads: exact on planes, within 0.1 at slants
    assert result.metrics["abs_err"] < 0.1
    assert result.metrics["model_abs_err"] < 1e-3  # the oracle's own depths, on the same pixels
    assert abs(result.metrics["median_bias"]) < 0.05 and abs(result.metrics["model_median_bias"]) < 1e-3
    every = _labeler(surface=None, consistency=ConsistencyFilter(r_max=1.0, n_min=1, n_neighbors=None))
    plain = every.run(OracleNet(scene), dm, tmp_path / "p", progress=False)
    assert result.metrics["kept_fraction"] < plain.metrics["kept_fraction"]  # pixels used once
    filtered = sorted((tmp_path / "r" / "filter" / scene.name).glob("*.pfm"))
    before = {p.name: p.read_bytes() for p in filtered}
    filtered[-1].unlink()  # killed before the scene's last view was written: the rerun redoes the scene in order
    manifest = tmp_path / "r" / "filter" / "manifest.json"
    manifest.write_text(json.dumps({**json.loads(manifest.read_text()), "complete": False}))
    _labeler(surface=None, consistency=fusing).run(OracleNet(scene), dm, tmp_path / "r", progress=False)
    assert {p.name: p.read_bytes() for p in sorted((tmp_path / "r" / "filter" / scene.name).glob("*.pfm"))} == before
