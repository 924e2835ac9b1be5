"""A pseudo-label round over files: known answers from an oracle network, resume, skipped scenes."""

import json
from pathlib import Path

import numpy as np
import pytest

from mvsself.io import read_pfm
from mvsself.pseudo import Fusion, Inference, PseudoLabeler, RoundLayout, stages
from mvsself.recon import ConsistencyFilter, PhotometricShift, PoissonSurface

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
    unfiltering = _labeler(surface=None, consistency=None)
    unfiltered = unfiltering.run(OracleNet(scene, noise=0), dm, tmp_path / "u", progress=False)
    assert unfiltered.metrics["kept_fraction"] > result.metrics["kept_fraction"]


def test_killed_round_resumes_without_redoing_finished_stages(tiny_synthetic, tmp_path, monkeypatch):
    dm = tiny_datamodule(tiny_synthetic)
    net = OracleNet(dm.scenes("train")[0])
    real_label = stages.LabelStage.run_item

    def killed(*args, **kwargs):
        raise KeyboardInterrupt("killed while rendering")

    monkeypatch.setattr(stages.LabelStage, "run_item", killed)
    with pytest.raises(KeyboardInterrupt):
        _labeler().run(net, dm, tmp_path / "round1", progress=False)
    finished = {p: p.stat().st_mtime_ns for p in (tmp_path / "round1").rglob("*") if p.is_file()}
    assert (tmp_path / "round1" / "surface" / "manifest.json") in finished

    def must_not_run(*args, **kwargs):
        raise AssertionError("a finished stage ran again")

    for stage in (stages.InferStage, stages.FilterStage, stages.FuseStage, stages.SurfaceStage):
        monkeypatch.setattr(stage, "run", must_not_run)
    monkeypatch.setattr(stages.LabelStage, "run_item", real_label)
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
    looser = ConsistencyFilter(r_max=2.0, n_min=1, n_neighbors=4)
    _labeler(consistency=looser).run(net, dm, tmp_path / "r", progress=False)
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


def test_the_round_layout_names_the_files_rounds_on_disk_have():
    layout = RoundLayout("/r")
    assert layout.inferred("scan1", 3) == (
        Path("/r/infer/scan1/00000003_depth.pfm"),
        Path("/r/infer/scan1/00000003_conf.pfm"),
        Path("/r/infer/scan1/00000003_cam.txt"),
    )
    assert layout.filtered("scan1", 12) == Path("/r/filter/scan1/00000012.pfm")
    assert layout.cloud("scan1") == Path("/r/fuse/scan1.ply") and layout.mesh("scan1") == Path("/r/surface/scan1.ply")
    assert layout.label("scan1", 3) == Path("/r/labels/scan1/00000003.pfm")
    assert layout.labels_dir == Path("/r/labels")


# the fingerprints rounds made before the stages were objects have, with _labeler()'s parameters and an
# OracleNet (all-zero weights) on the tiny data: a round on disk from then is reused, not redone
FINGERPRINTS = {
    "mlf": {
        "infer": "e09020b1aff05f13",
        "filter": "29cfddf082aef214",
        "fuse": "8be26f81b7587bb5",
        "surface": "58bb95f1fdcf6ca5",
        "labels": "ee055c0cbfd40938",
    },
    "off": {"infer": "e09020b1aff05f13", "filter": "4bc1ebd9a48e09d3", "labels": "a2ff4bdd832c9ee3"},
}


def test_stage_fingerprints_are_those_of_the_rounds_already_on_disk(tiny_synthetic):
    dm = tiny_datamodule(tiny_synthetic)
    net = OracleNet(dm.scenes("train")[0])
    for case, labeler in (("mlf", _labeler()), ("off", _labeler(surface=None, consistency=None))):
        round_stages = labeler.stages(net, dm, RoundLayout("/nowhere"))
        assert {stage.folder: stage.fingerprint for stage in round_stages} == FINGERPRINTS[case], case
    assert isinstance(_labeler(consistency=None).consistency, stages.KeepAll)  # `consistency: null` in YAML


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


def test_a_lean_shared_by_every_view_is_taken_out_of_the_labels(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    interval = scene.views[0].camera.depth_interval
    leaning = OracleNet(scene, noise=-0.6 * interval)  # every view 0.6 depth intervals nearer the camera
    consistency = ConsistencyFilter(r_max=3.0, n_min=1, n_neighbors=4)  # a shared lean passes the filter
    as_made = _labeler(surface=None, consistency=consistency).run(leaning, dm, tmp_path / "m", progress=False)
    assert as_made.metrics["median_bias"] == pytest.approx(-0.6 * interval, abs=0.02)
    labeler = _labeler(surface=None, consistency=consistency, shift=PhotometricShift())
    shifted = labeler.run(leaning, dm, tmp_path / "s", progress=False)
    assert shifted.metrics["shift_mean"] == pytest.approx(0.6 * interval, abs=0.1 * interval)
    assert abs(shifted.metrics["median_bias"]) < 0.1 * interval
    assert shifted.metrics["coverage"] == as_made.metrics["coverage"]  # moved, none added or removed
    chosen = json.loads((tmp_path / "s" / "labels" / scene.name / "shift.json").read_text())
    assert chosen["shift"] == shifted.metrics["shift_mean"] and not chosen["at_edge"]
    made = read_pfm(tmp_path / "m" / "labels" / scene.name / "00000002.pfm")
    moved = read_pfm(tmp_path / "s" / "labels" / scene.name / "00000002.pfm")
    np.testing.assert_allclose(moved[made > 0], made[made > 0] + np.float32(chosen["shift"]), rtol=0, atol=1e-4)
    assert (moved[made == 0] == 0).all()
    manifest = json.loads((tmp_path / "s" / "labels" / "manifest.json").read_text())
    assert manifest["params"]["shift"]["max_shift"] == 1.0


def test_a_round_killed_after_its_shift_was_chosen_keeps_that_shift(tiny_synthetic, tmp_path, monkeypatch):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    net = OracleNet(scene, noise=-0.5 * scene.views[0].camera.depth_interval)
    labeler = _labeler(surface=None, shift=PhotometricShift())
    real_write = stages.write_pfm
    written = []

    def killed_at_the_third_label(path, array):
        if "labels" in Path(path).parts:
            if len(written) == 2:
                raise KeyboardInterrupt("killed while writing labels")
            written.append(path)
        real_write(path, array)

    monkeypatch.setattr(stages, "write_pfm", killed_at_the_third_label)
    with pytest.raises(KeyboardInterrupt):
        labeler.run(net, dm, tmp_path / "r", progress=False)
    shift_file = tmp_path / "r" / "labels" / scene.name / "shift.json"
    chosen = shift_file.read_text()
    monkeypatch.setattr(stages, "write_pfm", real_write)
    monkeypatch.setattr(PhotometricShift, "estimate", lambda *a, **k: pytest.fail("the shift was chosen again"))
    resumed = labeler.run(net, dm, tmp_path / "r", progress=False)
    assert shift_file.read_text() == chosen
    fresh = _labeler(surface=None, shift=PhotometricShift()).run  # the same round, never stopped
    monkeypatch.undo()
    whole = fresh(net, dm, tmp_path / "whole", progress=False)
    for v in sorted(scene.pairs):
        np.testing.assert_array_equal(
            read_pfm(resumed.labels_dir / scene.name / f"{v:08d}.pfm"),
            read_pfm(whole.labels_dir / scene.name / f"{v:08d}.pfm"),
        )


def test_a_scene_that_keeps_its_previous_labels_keeps_them_unshifted(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    scene = dm.scenes("train")[0]
    good = _labeler().run(OracleNet(scene), dm, tmp_path / "round1", progress=False)
    noisy = OracleNet(scene)
    for i, (T, depth) in enumerate(noisy.views):  # nothing consistent: no surface, the previous labels kept
        noisy.views[i] = (T, np.where(depth > 0, depth + 7.0 * i, 0).astype(np.float32))
    wrong = _labeler(consistency=ConsistencyFilter(r_max=0.01, n_min=3, n_neighbors=4), shift=PhotometricShift())
    kept = wrong.run(noisy, dm, tmp_path / "round2", previous_labels=good.labels_dir, progress=False)
    assert not (kept.labels_dir / scene.name / "shift.json").exists() and kept.metrics["shift_mean"] == 0.0
    np.testing.assert_array_equal(
        read_pfm(kept.labels_dir / scene.name / "00000003.pfm"), read_pfm(good.labels_dir / scene.name / "00000003.pfm")
    )
