"""A task's cheap checks run before anything heavy is imported (tasks/preflight.py): a missing file, a data root
without its layout or a bad config value is named, with torch and Lightning never imported."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import mvsself
from mvsself.tasks import run_task
from mvsself.tasks.preflight import InputError, preflight

from support import CONF

HEAVY = ("torch", "lightning", "open3d")


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MVSSELF_ROOT"}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(mvsself.__file__).parents[1]), env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, *code], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_the_preflight_and_the_runner_import_no_training_code(tmp_path):
    code = "import sys, mvsself.tasks.preflight, mvsself.tasks.runner, mvsself.cli; print(sorted(sys.modules))"
    done = _python(["-c", code], tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    loaded = {name.split(".")[0] for name in eval(done.stdout)}
    assert not loaded & set(HEAVY)


def test_a_refused_task_names_the_file_without_importing_torch(tmp_path):
    """In a fresh process: each refusal, its message, and the heavy libraries still not imported after it."""
    script = tmp_path / "refuse.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import json, sys
            from hydra import compose, initialize_config_dir
            import mvsself.conf
            from mvsself.tasks import run_task
            cases = {{
                "ckpt": ["task=eval", "ckpt=missing.pt"],
                "root": ["task=eval", "ckpt=present.pt", "data=dtu", "data.root=nowhere"],
                "value": ["task=pseudo", "ckpt=present.pt", "pseudo.callback.labeler.fusion.unit=mm"],
            }}
            out = {{}}
            with initialize_config_dir({str(CONF)!r}, version_base="1.3"):
                for name, overrides in cases.items():
                    try:
                        run_task(compose("config", overrides), "run_" + name)
                    except Exception as error:
                        out[name] = [type(error).__name__, str(error)]
            out["heavy"] = sorted({{m.split(".")[0] for m in sys.modules}} & {set(HEAVY)!r})
            print(json.dumps(out))
            """
        )
    )
    (tmp_path / "present.pt").write_bytes(b"")
    done = _python([str(script)], tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.splitlines()[-1])
    assert out["ckpt"] == ["FileNotFoundError", "checkpoint missing.pt: no such file"]
    assert out["root"][0] == "FileNotFoundError" and "data.root nowhere: no such folder" in out["root"][1]
    assert out["value"][0] == "InputError" and out["value"][1].startswith("pseudo.callback.labeler.fusion: fusion unit")
    assert out["heavy"] == []
    # every refused run's folder holds what a run leaves: its config and metrics.json with the error
    run = tmp_path / "run_ckpt"
    assert sorted(p.name for p in run.iterdir()) == [".mvsself.lock", "config.yaml", "metrics.json"]
    assert json.loads((run / "metrics.json").read_text())["error"] == "FileNotFoundError: " + out["ckpt"][1]


def test_the_command_line_answers_a_missing_checkpoint_with_its_name_and_exit_code_2(tmp_path):
    done = _python(["-m", "mvsself", "task=eval", "ckpt=junk.pt", "hydra.run.dir=run"], tmp_path)
    assert done.returncode == 2, done.stderr[-3000:]
    said = done.stdout + done.stderr
    assert "checkpoint junk.pt: no such file" in said and "Traceback" not in said


def _cfg(overrides: list[str]):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides)


def _scene(root: Path, name: str) -> None:
    for folder in ("cams", "images"):
        (root / name / folder).mkdir(parents=True)


@pytest.mark.parametrize(
    ("overrides", "error", "message"),
    [
        (["task=pseudo"], InputError, "task=pseudo makes labels with a trained network: give ckpt=PATH"),
        (["task=eval", "ckpt={tmp}"], FileNotFoundError, "checkpoint {tmp}: a folder, not a file"),
        (["task=summary"], InputError, "give summary.dir="),
        (["task=summary", "summary.dir={tmp}/none"], FileNotFoundError, "{tmp}/none: no such multirun folder"),
        (["task=train_sup", "ckpt={ckpt}"], InputError, "set data.depth_source.train=gt"),
        (["task=eval", "ckpt={ckpt}", "data=dtu", "data.root={tmp}/empty"], InputError, "an empty folder"),
        (
            ["task=eval", "ckpt={ckpt}", "data=dtu_scan24", "data.root={tmp}/scenes"],
            FileNotFoundError,
            "no folder scan24/ for the train scene 'scan24' (the test layout: scan24/cams/",
        ),
        (["task=eval", "ckpt={ckpt}", "depth_thresholds=[2,-1]"], InputError, "depth_thresholds must be positive"),
        (["task=eval", "ckpt={ckpt}", "depth_thresholds_unit=mm"], InputError, "depth_thresholds_unit must be one"),
        (["task=eval", "ckpt={ckpt}", "eval.consistency.unit=interval"], InputError, "needs relative: false"),
        (
            ["task=pseudo", "ckpt={ckpt}", "pseudo.labels.unit=interval", "pseudo.labels.spread=true"],
            InputError,
            "pseudo.labels: mesh labels with a spread need unchecked_spread > 0 (unit: interval)",
        ),
        (
            ["task=train_unsup", "loss.weights.perceptual=0.1", "loss.vgg_weights={tmp}/vgg.pth"],
            FileNotFoundError,
            "loss.vgg_weights {tmp}/vgg.pth: no such file",
        ),
    ],
)
def test_each_cheap_check_names_what_is_wrong(overrides, error, message, tmp_path):
    ckpt = tmp_path / "w.pt"
    ckpt.write_bytes(b"")
    (tmp_path / "empty").mkdir()
    _scene(tmp_path / "scenes", "other")
    fill = {"tmp": tmp_path, "ckpt": ckpt}
    with pytest.raises(error, match=re.escape(message.format(**fill))):
        preflight(_cfg([o.format(**fill) for o in overrides]), tmp_path / "run")


def test_good_inputs_pass_and_a_pipeline_rerun_reads_no_checkpoint(tmp_path):
    ckpt = tmp_path / "w.pt"
    ckpt.write_bytes(b"")
    _scene(tmp_path, "scan24")
    for overrides in (
        ["task=eval", f"ckpt={ckpt}"],
        ["task=eval", f"ckpt={ckpt}", "data=dtu_scan24", f"data.root={tmp_path}"],
        ["task=pseudo", f"ckpt={ckpt}", "pseudo.consistency.unit=interval", "pseudo.labels.unit=interval"],
        ["task=generate", "ckpt=unused.pt"],
    ):
        preflight(_cfg(overrides), tmp_path / "run")
    run = tmp_path / "pipeline"
    with pytest.raises(FileNotFoundError, match=re.escape("checkpoint gone.pt")):
        preflight(_cfg(["task=pipeline", "ckpt=gone.pt"]), run)
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "unsup_final.pt").write_bytes(b"")
    preflight(_cfg(["task=pipeline", "ckpt=gone.pt"]), run)  # the run's own initialisation is kept


def test_a_refusal_into_a_folder_held_by_another_run_names_the_folder_and_leaves_it_as_it_was(tmp_path):
    import fcntl

    run = tmp_path / "run"
    run.mkdir()
    with open(run / ".mvsself.lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(RuntimeError, match=re.escape(f"is writing to {run}; wait for it")):
            run_task(_cfg(["task=eval", "ckpt=missing.pt"]), run)
    assert sorted(p.name for p in run.iterdir()) == [".mvsself.lock"]
