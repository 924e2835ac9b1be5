"""Structure from motion of a folder of photographs (pycolmap): a known answer on the built-in generator's
renders, a photograph that does not register, resumed stages, and the folder's checks before any work.

The known answer: 8 views of a generator scene at 320x240, anti-aliased like a camera (2x2 rays a pixel), and
an unrelated noise photograph beside them -> structure from motion -> the layout's cameras against the
generator's after a similarity of the centres. Measured here (2 shared cores, over three runs): 8/8 registered
at 0.24-0.27 px, 0.11-0.14 deg mean (0.20-0.25 max) relative-rotation error, centres 0.09-0.12 % (0.17-0.23 %
max) of the mean depth, the principal point at the image centre (8 views: too few to refine it). The slow test,
at 640x480 with 10 views and the principal point refined: 0.13 deg mean (0.26 max), 0.04 % (0.11 % max); the
same with it at the centre, where the generator puts it: 0.045 deg; 20 views, refined: 0.045 deg, 0.02 %.
"""

import ast
import json
import shutil
import sys
import time
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mvsself.io import read_cam_file, read_pfm
from mvsself.photos import ImportParams, import_colmap
from mvsself.photos.folder import check_sfm_output, layout_size, scan_photo_folder
from mvsself.photos.sfm import CAMERA_MODELS, SUMMARY, SfmParams, pose_errors, run_sfm, similarity_umeyama
from mvsself.tasks.preflight import InputError

needs_pycolmap = pytest.mark.skipif(find_spec("pycolmap") is None, reason="pycolmap (the photos extra) missing")
NOISE = "zz_unrelated.png"  # sorts last: the views of the layout keep the rendered order


@dataclass
class Rendered:
    folder: Path  # the photographs (and a text file, which is skipped)
    truth: dict[str, np.ndarray]  # photograph name -> the generator's cam_T_world
    mean_depth: float


def render(root: Path, size: tuple[int, int], n_views: int) -> Rendered:
    """A scan of the built-in generator as photographs ``view00.png``..., with an unrelated noise photograph."""
    from mvsself.data.synthetic import GeneratorConfig, generate_dataset

    cfg = GeneratorConfig(
        train_scans=[1],
        val_scans=[],
        test_scans=[],
        n_views=n_views,
        n_pair_sources=3,
        image_size=size,
        hr_factor=1,
        supersample=2,  # 2x2 rays a pixel, averaged: anti-aliased like a camera
        n_lights=1,
        test_light=0,
        gt_point_spacing=4.0,
        obs_mask_resolution=8.0,
    )
    generate_dataset(root / "synthetic", cfg, progress=False)
    folder = root / "photos"
    folder.mkdir()
    truth, depths = {}, []
    for v in range(n_views):
        name = f"view{v:02d}.png"
        shutil.copyfile(
            root / "synthetic" / "Rectified" / "scan1_train" / f"rect_{v + 1:03d}_0_r5000.png", folder / name
        )
        truth[name] = read_cam_file(root / "synthetic" / "Cameras" / "train" / f"{v:08d}_cam.txt").cam_T_world
        depth = read_pfm(root / "synthetic" / "Depths" / "scan1_train" / f"depth_map_{v:04d}.pfm")
        depths.append(depth[depth > 0])
    noise = np.random.default_rng(0).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
    Image.fromarray(noise).save(folder / NOISE)
    (folder / "notes.txt").write_text("not a photograph")
    return Rendered(folder, truth, float(np.concatenate(depths).mean()))


def layout_errors(scene_dir: Path, truth: dict[str, np.ndarray], mean_depth: float) -> dict[str, float]:
    """The imported cameras (``views.txt`` names them) against the true ones."""
    names = [line.split(" ", 2)[2] for line in (scene_dir / "views.txt").read_text().splitlines()[1:]]
    est = [read_cam_file(scene_dir / "cams" / f"{v:08d}_cam.txt").cam_T_world for v in range(len(names))]
    return pose_errors(np.stack(est), np.stack([truth[n] for n in names])).as_dict(mean_depth)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Rendered:
    return render(tmp_path_factory.mktemp("rendered"), (320, 240), 8)


@pytest.fixture(scope="module")
def reconstructed(rendered, tmp_path_factory):
    """(work folder, summary, seconds, the import's summary) of the default structure from motion."""
    root = tmp_path_factory.mktemp("sfm")
    start = time.perf_counter()
    summary = run_sfm(rendered.folder, root / "work", SfmParams(), progress=False)
    seconds = time.perf_counter() - start
    imported = import_colmap(
        summary.model_dir, rendered.folder, root / "layout", "synth", ImportParams(), progress=False
    )
    return root / "work", summary, seconds, imported


# ------------------------------------------------------------------------------------------- known answers


def test_umeyama_recovers_a_similarity_and_pose_errors_of_a_similar_copy_are_zero():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(10, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    s, t = 2.5, np.array([1.0, -2.0, 3.0])
    scale, R_found, t_found = similarity_umeyama(points, s * points @ R.T + t)
    assert scale == pytest.approx(s) and np.allclose(R_found, R) and np.allclose(t_found, t)

    poses = []
    for c in points:  # world->camera of cameras at the points, random orientations
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        T = np.eye(4)
        T[:3, :3] = q * np.sign(np.linalg.det(q))
        T[:3, 3] = -T[:3, :3] @ c
        poses.append(T)
    poses = np.stack(poses)
    # the same cameras in a world moved by x' = s R x + t: cam_T_world' = [R_c R^T, s t_c - R_c R^T t] (scaled)
    moved = poses.copy()
    moved[:, :3, :3] = poses[:, :3, :3] @ R.T
    moved[:, :3, 3] = s * poses[:, :3, 3] - np.einsum("nij,j->ni", moved[:, :3, :3], t)
    errors = pose_errors(poses, moved)
    assert errors.rotation_deg.max() < 1e-6 and errors.center.max() < 1e-9 * s and errors.scale == pytest.approx(s)


def test_the_camera_models_are_those_the_reader_reads():
    from mvsself.io.colmap import CAMERA_MODELS as READ

    assert set(CAMERA_MODELS) == set(READ)


@needs_pycolmap
def test_cameras_of_the_rendered_scene_match_the_generators_after_a_similarity(rendered, reconstructed):
    _, summary, seconds, imported = reconstructed
    assert summary.n_images == 9 and summary.n_registered == 8
    assert summary.mean_reprojection_error_px < 0.5
    assert summary.n_points > 200 and summary.mean_track_length > 2.5
    assert [c["model"] for c in summary.cameras] == ["SIMPLE_RADIAL"] and summary.cameras[0]["images"] == 8
    errors = layout_errors(imported.scene_dir, rendered.truth, rendered.mean_depth)
    # measured 0.11 / 0.20 deg and 0.09 / 0.17 % (see the module docstring)
    assert errors["rotation_mean_deg"] < 0.3 and errors["rotation_max_deg"] < 0.6
    assert errors["center_mean_pct_depth"] < 0.3 and errors["center_max_pct_depth"] < 0.6
    true_K = read_cam_file(rendered.folder.parent / "synthetic" / "Cameras" / "train" / "00000000_cam.txt").K
    K = read_cam_file(imported.scene_dir / "cams" / "00000000_cam.txt").K
    assert K[0, 0] == pytest.approx(true_K[0, 0], rel=0.01)  # the undistortion's zoom and the fit: within 1 %
    assert np.allclose(K[:2, 2], true_K[:2, 2], atol=1.0)  # the principal point, this project's convention
    assert seconds < 20


@needs_pycolmap
def test_a_photograph_that_does_not_register_is_named_and_the_layout_made_of_the_rest(rendered, reconstructed):
    work, summary, _, imported = reconstructed
    assert summary.unregistered == [NOISE]
    written = json.loads((work / SUMMARY).read_text())
    assert written["unregistered"] == [NOISE] and written["n_registered"] == 8 and written["n_images"] == 9
    assert set(written["times_s"]) == {"features", "matches", "sparse"}
    assert imported.n_views == 8
    names = [line.split(" ", 2)[2] for line in (imported.scene_dir / "views.txt").read_text().splitlines()[1:]]
    assert names == sorted(rendered.truth)
    assert sorted(p.name for p in (imported.scene_dir / "images").iterdir()) == [f"{v:08d}.png" for v in range(8)]


@needs_pycolmap
def test_a_rerun_skips_the_finished_stages_and_a_changed_parameter_redoes_its_stage_and_those_after(
    rendered, reconstructed, tmp_path
):
    work, first, seconds, _ = reconstructed
    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    markers = {stage: (copy / stage / "done.json").read_text() for stage in ("features", "matches", "sparse")}
    start = time.perf_counter()
    again = run_sfm(rendered.folder, copy, SfmParams(), progress=False)
    assert again.skipped == ["features", "matches", "sparse"]
    assert time.perf_counter() - start < max(1.0, seconds / 3)
    assert again.times_s == first.times_s and again.unregistered == first.unregistered
    assert {stage: (copy / stage / "done.json").read_text() for stage in markers} == markers

    sequential = run_sfm(rendered.folder, copy, SfmParams(matcher="sequential", sequential_overlap=4), progress=False)
    assert sequential.skipped == ["features"] and sequential.matcher == "sequential"
    assert (copy / "features" / "done.json").read_text() == markers["features"]
    assert (copy / "matches" / "done.json").read_text() != markers["matches"]
    assert sequential.n_registered == 8  # 4 neighbours by name: the rendered views follow the rig's path
    assert not list(copy.glob(".*.tmp"))


@needs_pycolmap
def test_task_sfm_writes_a_layout_that_the_logged_command_trains_on_and_a_rerun_skips_everything(
    rendered, reconstructed, tmp_path, caplog
):
    from hydra import compose, initialize_config_dir

    from mvsself.tasks import run_task
    from mvsself.tasks.building import build_datamodule

    from support import CONF

    out = tmp_path / "out"
    shutil.copytree(reconstructed[0], out / "synth" / "sfm")  # its stages finished: the task imports
    overrides = [f"photos.images={rendered.folder}", f"photos.out={out}", "photos.scene=synth", "photos.progress=false"]
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", ["task=sfm", *overrides])
    with caplog.at_level("INFO"):
        metrics = run_task(cfg, tmp_path / "run")
    assert metrics["sfm/registered"] == 8 and metrics["sfm/images"] == 9 and metrics["layout/views"] == 8
    written = json.loads((tmp_path / "run" / SUMMARY).read_text())
    assert written["unregistered"] == [NOISE] and written["layout"]["views"] == 8 and "import" in written["times_s"]
    assert json.loads((out / "synth" / "sfm" / SUMMARY).read_text()) == written
    command = next(r.getMessage() for r in caplog.records if r.getMessage().startswith("next, train on it:"))
    data = [a.strip("'") for a in command.split("python run.py ", 1)[1].split(" ")]
    assert data == ["experiment=photos_cpu", f"photos.out={out}", "photos.scene=synth"]  # 320x240: 160x120
    with initialize_config_dir(str(CONF), version_base="1.3"):
        train = compose("config", ["task=train_unsup", *data])
    scene = build_datamodule(train).scenes("train")[0]  # the layout the training reads
    assert scene.name == "synth" and len(scene.views) == 8 and len(scene.pairs[0]) == 7

    again = run_task(cfg, tmp_path / "run2")
    assert again["layout/views"] == 8
    rerun = json.loads((tmp_path / "run2" / SUMMARY).read_text())
    assert rerun["skipped"] == ["features", "matches", "sparse"] and rerun["layout"]["written"] == 0


@needs_pycolmap
def test_photographs_of_two_sizes_get_a_camera_each_and_one_layout(rendered, tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in rendered.truth:
        image = Image.open(rendered.folder / name)
        if name in ("view02.png", "view05.png"):  # another camera: 400x300, the same field of view
            image = image.resize((400, 300), Image.Resampling.BICUBIC)
        image.save(folder / name)
    summary = run_sfm(folder, tmp_path / "work", SfmParams(), progress=False)
    assert "pycolmap" not in sys.modules  # the stages ran in processes of their own (no test imports it either)
    assert summary.n_registered == 8
    assert [(c["width"], c["height"], c["images"]) for c in summary.cameras] == [(320, 240, 6), (400, 300, 2)]
    imported = import_colmap(
        summary.model_dir, folder, tmp_path / "layout", "two", ImportParams(image_size=(320, 240)), progress=False
    )
    assert imported.n_views == 8 and imported.image_size == (320, 240)
    errors = layout_errors(imported.scene_dir, rendered.truth, rendered.mean_depth)
    assert errors["rotation_mean_deg"] < 0.3 and errors["center_mean_pct_depth"] < 0.3  # measured 0.12, 0.15


@needs_pycolmap
def test_a_stages_error_in_its_process_is_raised_with_its_message_and_its_stage_left_unfinished(tmp_path):
    folder = _photos(tmp_path / "noise", 3, size=(160, 120))  # noise shares no features: no model
    with pytest.raises(RuntimeError, match=r"structure from motion of .*noise found no model of 3 or more"):
        run_sfm(folder, tmp_path / "work", SfmParams(), progress=False)
    assert sorted(p.name for p in (tmp_path / "work").iterdir()) == [".sfm.lock", ".sparse.tmp", "features", "matches"]
    assert not (tmp_path / "work" / ".sparse.tmp" / "result.json").exists()


@needs_pycolmap
def test_a_stages_process_ended_by_a_signal_is_named_with_the_stage(tmp_path, monkeypatch):
    crash = tmp_path / "crash.sh"  # stands in for the Python that runs the stage
    crash.write_text("#!/bin/sh\nkill -SEGV $$\n")
    crash.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(crash))
    with pytest.raises(
        RuntimeError, match=r"features stage \(pycolmap\) ended with signal SIGSEGV in .*\.features\.tmp"
    ):
        run_sfm(_photos(tmp_path / "photos", 3), tmp_path / "work", SfmParams(), progress=False)


def test_auto_matching_is_exhaustive_for_a_small_set_and_sequential_for_a_long_one():
    params = SfmParams(exhaustive_max_images=100)
    assert params.resolved_matcher(100) == "exhaustive" and params.resolved_matcher(101) == "sequential"
    assert SfmParams(matcher="sequential").resolved_matcher(5) == "sequential"
    with pytest.raises(ValueError, match=r"photos\.matcher must be one of"):
        SfmParams(matcher="vocab_tree")
    with pytest.raises(ValueError, match=r"photos\.camera_model must be one of"):
        SfmParams(camera_model="OPENCV_FISHEYE")


@pytest.mark.slow
@needs_pycolmap
def test_the_full_size_measurement_at_640x480(tmp_path):
    """The issue's measurement: 10 views at 640x480, anti-aliased; prints the numbers (measured: 10/10 at
    0.33 px, 0.13 deg mean / 0.26 max, centres 0.04 % / 0.11 % of the mean depth, 7-11 s of structure from
    motion after 30 s of rendering)."""
    scene = render(tmp_path, (640, 480), 10)
    start = time.perf_counter()
    summary = run_sfm(scene.folder, tmp_path / "work", SfmParams(), progress=False)
    imported = import_colmap(summary.model_dir, scene.folder, tmp_path / "layout", "synth", progress=False)
    errors = layout_errors(imported.scene_dir, scene.truth, scene.mean_depth)
    print(json.dumps({"seconds": time.perf_counter() - start, **errors, "summary": summary.times_s}, indent=1))
    assert summary.n_registered == 10 and summary.unregistered == [NOISE]
    assert errors["rotation_mean_deg"] < 0.2 and errors["center_mean_pct_depth"] < 0.2


# ----------------------------------------------------------------------------------------------- bad inputs


def _photos(folder: Path, n: int, size=(40, 30), suffix=".png") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(n)
    for i in range(n):
        Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)).save(folder / f"p{i}{suffix}")
    return folder


def _nothing_written(root: Path, before: list[str]) -> None:
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == before


def test_a_missing_folder_or_fewer_than_three_photographs_are_refused_naming_them(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        scan_photo_folder(tmp_path / "none")
    folder = _photos(tmp_path / "two", 2)
    (folder / "readme.md").write_text("x")
    with pytest.raises(InputError, match=r"holds 2 photographs: p0.png, p1.png .*needs at least 3"):
        scan_photo_folder(folder)


def test_other_files_are_skipped_and_logged_and_undecodable_photographs_refused_by_name(tmp_path, caplog):
    folder = _photos(tmp_path / "photos", 3, suffix=".JPG")  # suffixes in any case
    (folder / "notes.txt").write_text("x")
    (folder / "sub").mkdir()
    with caplog.at_level("INFO", logger="mvsself.photos.folder"):
        photos = scan_photo_folder(folder)
    assert photos.names == ("p0.JPG", "p1.JPG", "p2.JPG") and photos.skipped == ("notes.txt", "sub/")
    assert "skipped 2 entries that are not photographs: notes.txt, sub/" in caplog.text
    (folder / "junk.png").write_bytes(b"not a png at all")
    data = (folder / "p1.JPG").read_bytes()
    (folder / "p1.JPG").write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(InputError, match=r"2 photographs do not decode: junk.png \(.*\); p1.JPG \(.*truncated"):
        scan_photo_folder(folder)


def test_an_unchanged_folder_is_read_once_and_a_changed_photograph_read_again(tmp_path, caplog, monkeypatch):
    from mvsself.photos import folder as photo_folder

    folder = _photos(tmp_path / "photos", 3)
    (folder / "notes.txt").write_text("x")
    read = []
    decoded_size = photo_folder.decoded_size
    monkeypatch.setattr(photo_folder, "decoded_size", lambda path: read.append(path.name) or decoded_size(path))
    with caplog.at_level("INFO", logger="mvsself.photos.folder"):
        first, second = scan_photo_folder(folder), scan_photo_folder(folder)  # the preflight's, then the task's
    assert second == first and read == ["p0.png", "p1.png", "p2.png"]
    assert caplog.text.count("skipped 1 entries") == 1
    Image.new("RGB", (80, 60)).save(folder / "p1.png")  # another photograph under the same name
    assert scan_photo_folder(folder).sizes["p1.png"] == (80, 60) and len(read) == 6


def test_photographs_of_several_sizes_get_a_camera_each_and_need_one_layout_size(tmp_path, caplog):
    folder = _photos(tmp_path / "photos", 3)
    Image.new("RGB", (80, 60)).save(folder / "big.png")
    Image.new("RGB", (30, 40)).save(folder / "tall.png")
    with caplog.at_level("INFO", logger="mvsself.photos.folder"):
        photos = scan_photo_folder(folder)
    assert photos.by_size() == {(80, 60): ["big.png"], (40, 30): ["p0.png", "p1.png", "p2.png"], (30, 40): ["tall.png"]}
    assert "photographs of 3 sizes, one camera each: 80x60 (1), 40x30 (3), 30x40 (1)" in caplog.text
    sizes = list(photos.by_size())
    with pytest.raises(InputError, match=r"photos.image_size: the photographs have sizes .* set photos.image_size"):
        layout_size(sizes, None, None)
    layout_size(sizes, [64, 48], None)
    layout_size([(80, 60), (40, 30)], None, 40)  # max_side brings both to 40x30


def test_an_output_folder_holding_another_dataset_or_import_is_refused_unless_overwrite(tmp_path):
    images = _photos(tmp_path / "photos", 3)
    scene = tmp_path / "out" / "scene"
    check_sfm_output(scene, images, overwrite=False)  # new
    scene.mkdir(parents=True)
    (scene / "sfm").mkdir()
    check_sfm_output(scene, images, overwrite=False)  # only its own (unfinished) structure from motion
    (scene / "cams").mkdir()
    with pytest.raises(FileExistsError, match=r"holds other files \(cams\)"):
        check_sfm_output(scene, images, overwrite=False)
    check_sfm_output(scene, images, overwrite=True)
    (scene / "import.json").write_text(json.dumps({"source": {"model": "/elsewhere/sparse/0"}}))
    with pytest.raises(FileExistsError, match=r"holds another import \(of /elsewhere/sparse/0\)"):
        check_sfm_output(scene, images, overwrite=False)
    (scene / "import.json").write_text(json.dumps({"source": {"model": str((scene / "sfm/sparse/0").resolve())}}))
    check_sfm_output(scene, images, overwrite=False)  # its own import: redone or resumed
    (scene / "sfm" / "features").mkdir()
    (scene / "sfm" / "features" / "done.json").write_text(json.dumps({"params": {"folder": "/other/photos"}}))
    with pytest.raises(FileExistsError, match=r"structure from motion of another folder \(/other/photos\)"):
        check_sfm_output(scene, images, overwrite=False)


def test_a_missing_pycolmap_is_an_error_naming_the_extra(monkeypatch):
    from mvsself.photos import folder, sfm

    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import pycolmap raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'mvsself\[photos\]'"):
        sfm.require_pycolmap()
    monkeypatch.setattr(folder.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ImportError, match=r"pip install 'mvsself\[photos\]'"):
        folder.check_pycolmap()


def test_the_folder_checks_import_only_the_standard_library():
    """folder.py's own imports (the package's __init__ aside): the checks run before torch or pycolmap load."""
    source = (Path(__file__).resolve().parents[2] / "src" / "mvsself" / "photos" / "folder.py").read_text()
    top = set()
    for node in ast.parse(source).body:
        if isinstance(node, ast.Import):
            top |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            top.add((node.module or "").split(".")[0])
    assert top <= {"__future__", "importlib", "json", "logging", "collections", "dataclasses", "pathlib"}
