"""``mvsself --help``: Hydra's app help, its config groups listed in one pass over the config sources."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import ConfigCompositionException

from mvsself import cli, cli_help

from support import ROOT


def _is_hydra_group(group: str) -> bool:
    return group == "hydra" or group.startswith("hydra/")


def test_the_fast_listing_equals_hydras_for_app_and_hydra_groups():
    with initialize_config_module(config_module="mvsself.conf", version_base="1.3"):
        hydra = GlobalHydra.instance().hydra
        groups = cli_help.list_group_options(hydra.config_loader.get_sources())
        for keep in (_is_hydra_group, lambda g: not _is_hydra_group(g)):  # Hydra's: seconds each
            assert cli_help.format_group_options(groups, keep) == hydra.format_config_groups(keep)
    assert groups["experiment/ablation/filtering"] == ["off", "on"]
    schemas = ["consistency", "consistency_labels", "fusion", "generator", "inference", "label_check", "label_shift"]
    schemas += ["mesh_labels"]
    assert groups["schema"] == [*schemas, "photos", "pseudo", "surface"]
    assert groups["pseudo/labels"] == ["consistency", "mesh", "soft"]
    assert groups["pseudo/shift"] == ["none", "photometric"]
    assert groups["pseudo/check"] == ["none", "photometric"]
    assert "hydra/launcher" in groups and "trainer/base" in groups


def test_format_group_options_writes_hydras_layout():
    groups = {"b": ["y", "x"], "a/c": ["z"], "hydra/launcher": ["basic"]}
    app = lambda g: not _is_hydra_group(g)  # noqa: E731
    assert cli_help.format_group_options(groups, app) == "a/c: z\nb: y, x\n"
    assert cli_help.format_group_options(groups, app, compact=False) == "a/c:\n  z\nb:\n  y\n  x\n"


def test_help_lists_user_groups_and_prints_the_overridden_config(tmp_path):
    user = tmp_path / "conf"
    (user / "mygroup" / "sub").mkdir(parents=True)
    (user / "mygroup" / "one.yaml").write_text("a: 1\n")
    (user / "mygroup" / "sub" / "two.yaml").write_text("b: 2\n")
    (user / "data").mkdir()
    (user / "data" / "mine.yaml").write_text("n_views: 3\n")
    extra = tmp_path / "extra"
    (extra / "viasearchpath").mkdir(parents=True)
    (extra / "viasearchpath" / "three.yaml").write_text("c: 3\n")
    args = ["--config-dir", user, "pseudo.consistency.r_max=3", f"hydra.searchpath=[file://{extra}]"]
    env = {**os.environ, "PYTHONPATH": str(Path(cli.__file__).parents[1])}  # this package, not an installed one
    done = subprocess.run(
        [sys.executable, ROOT / "run.py", "-h", *args], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    for line in (
        "data: dtu, dtu_scan24, mine, photos, synthetic, tanks",
        "mygroup: one",
        "mygroup/sub: two",
        "viasearchpath: three",
        "experiment/ablation/filtering: off, on",
        "schema: consistency, consistency_labels, fusion, generator, inference, label_check, label_shift, mesh_labels, "
        "photos, pseudo, surface",
        "pseudo/labels: consistency, mesh, soft",
        "pseudo/shift: none, photometric",
        "pseudo/check: none, photometric",
        "== Config ==",
        "    r_max: 3.0",
    ):
        assert line in lines, f"{line!r} not in the help:\n{done.stdout}"
    assert not any(line.startswith("hydra/") for line in lines)


def test_a_bad_override_fails_with_hydras_message(monkeypatch):
    from hydra._internal.hydra import Hydra

    monkeypatch.setattr(sys, "argv", ["run.py", "--help", "pseudo.consistency.r_maxx=3"])
    listing = Hydra.format_config_groups
    try:
        with pytest.raises(ConfigCompositionException, match=r"Could not override 'pseudo\.consistency\.r_maxx'"):
            cli.main()
    finally:
        GlobalHydra.instance().clear()
    assert Hydra.format_config_groups is listing


def test_hydras_listing_is_back_after_the_help(monkeypatch):
    from hydra._internal.hydra import Hydra

    before = Hydra.format_config_groups
    monkeypatch.setattr(cli_help, "list_group_options", lambda sources: 1 / 0)  # the fast listing fails
    with cli_help.fast_group_listing():
        assert Hydra.format_config_groups is not before
        with initialize_config_module(config_module="mvsself.conf", version_base="1.3"):
            hydra = GlobalHydra.instance().hydra
            assert "pseudo: default, gpu\n" in hydra.format_config_groups(lambda g: g == "pseudo")
    assert Hydra.format_config_groups is before
