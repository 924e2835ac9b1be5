"""The package as users install it: a wheel (not editable) in a fresh venv, run from a folder of its own."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from support import ROOT, generator_overrides, tiny_generator


def _run(*args, cwd=None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "MVSSELF_ROOT"}  # as a user's shell: no checkout
    done = subprocess.run([str(a) for a in args], cwd=cwd, capture_output=True, text=True, env=env)
    assert done.returncode == 0, f"{args}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


def _not_the_sources(folder: str, names: list[str]) -> list[str]:
    """What a build does not read: the checkout's own runs, data, venv and caches, and earlier builds."""
    top = Path(folder) == ROOT
    return [
        n
        for n in names
        if n == "__pycache__"
        or n.endswith(".egg-info")
        or (top and (n.startswith(".") or n in {"build", "data", "outputs"}))
    ]


@pytest.mark.slow  # builds a wheel and a venv (about a minute): `make test-slow`
def test_wheel_installs_and_runs_from_an_empty_folder_with_a_user_config_folder(tmp_path):
    # built from a copy: setuptools leaves build/ and *.egg-info/ in the folder it builds
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=_not_the_sources)
    wheels = tmp_path / "wheels"
    _run(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", wheels, source)
    (wheel,) = wheels.glob("mvsself-*.whl")
    venv = tmp_path / "venv"
    _run(sys.executable, "-m", "venv", "--without-pip", venv)
    fresh_python = venv / "bin" / "python"
    fresh_site = Path(_run(fresh_python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").strip())
    # the dependencies from this venv (a path line: its .pth files, among them the editable mvsself, stay unread)
    (fresh_site / "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(sys.executable, "-m", "pip", "--python", fresh_python, "install", "-q", "--no-deps", wheel)

    work = tmp_path / "work"
    (work / "my_conf" / "experiment").mkdir(parents=True)
    (work / "my_conf" / "experiment" / "mine.yaml").write_text("# @package _global_\nseed: 7\ntask: generate\n")
    where = _run(fresh_python, "-c", "import mvsself; print(mvsself.__file__)", cwd=work)
    assert Path(where).resolve().is_relative_to(venv.resolve()), where
    mvsself = venv / "bin" / "mvsself"
    job = _run(mvsself, "--cfg", "job", cwd=work)
    assert "task: pipeline" in job and "model:" in job
    mine = _run(mvsself, "--config-dir", "my_conf", "experiment=mine", "--cfg", "job", cwd=work)
    assert "seed: 7" in mine and "task: generate" in mine

    overrides = generator_overrides(tiny_generator())
    _run(
        mvsself,
        "--config-dir",
        "my_conf",
        "experiment=mine",
        "data.root=syn",
        "hydra.run.dir=out",
        *overrides,
        cwd=work,
    )
    assert any((work / "syn").iterdir()) and not (work / "data").exists()
    assert json.loads((work / "out" / "metrics.json").read_text())["time/generate_s"] > 0
    assert (work / "out" / "mvsself.log").is_file()
    _run(fresh_python, "-m", "mvsself", "--help", cwd=work)

    # a checkpoint that is none, or is missing: one line that names the file, no traceback
    (work / "x.ckpt").write_text("not a checkpoint")
    for ckpt, says in (("x.ckpt", "x.ckpt: not a PyTorch checkpoint"), ("nope.pt", "nope.pt: no such file")):
        args = [mvsself, "task=eval", f"ckpt={ckpt}", "data.root=syn", "hydra.run.dir=bad", *overrides]
        env = {k: v for k, v in os.environ.items() if k != "MVSSELF_ROOT"}
        done = subprocess.run([str(a) for a in args], cwd=work, capture_output=True, text=True, env=env)
        assert done.returncode == 2, done.stderr[-2000:]
        assert says in done.stdout + done.stderr and "Traceback" not in done.stdout + done.stderr
