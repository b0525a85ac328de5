"""The package works where it is installed (issue 23): the shipped policies are package data
of the wheel, found by ``mav_sat.shipped`` in an installed package or in the checkout; the
license is declared as SPDX with its file.

Builds nothing (a wheel takes a minute): reads the build configuration and checks the
resolver against both layouts.
"""

from __future__ import annotations

import fnmatch
import sys
from pathlib import Path

import pytest

from mav_sat import shipped
from mav_sat.cli import main

if sys.version_info >= (3, 11):
    import tomllib
else:  # the core install's backport
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def _setup_kwargs():
    from distutils.core import run_setup  # setuptools' own copy; reads setup.py's setup() call only

    return run_setup(str(ROOT / "setup.py"), stop_after="init")


def test_every_shipped_policy_is_package_data_of_the_wheel():
    dist = _setup_kwargs()
    assert dist.package_dir.get("mav_sat.policies") == "policies"
    assert {"mav_sat.policies", "mav_sat.policies.beyond"} <= set(dist.packages)
    shipped_files = sorted(p.relative_to(ROOT / "policies") for p in (ROOT / "policies").rglob("*.npz"))
    assert len(shipped_files) >= 10
    for rel in shipped_files:
        package = ".".join(("mav_sat.policies", *rel.parent.parts))
        globs = dist.package_data.get(package, [])
        assert any(fnmatch.fnmatch(rel.name, g) for g in globs), \
            f"policies/{rel} is not package data of {package} in setup.py (globs {globs})"


def test_every_python_package_of_the_tree_is_in_the_wheel():
    dist = _setup_kwargs()
    for top in ("mav_sat",):
        for init in (ROOT / top).rglob("__init__.py"):
            name = ".".join(init.parent.relative_to(ROOT).parts)
            assert name in dist.packages, f"{name} is not packaged"


def test_the_license_is_spdx_with_its_file():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "the mav_sat authors" in text


def test_the_checkout_finds_its_shipped_policies():
    assert shipped.shipped_policies_dir() == ROOT / "policies"
    assert shipped.shipped_policy("n4_d.npz") == ROOT / "policies" / "n4_d.npz"
    assert shipped.shipped_policy("beyond/n8_m4.npz").is_file()


def test_an_installed_package_finds_them_inside_itself(tmp_path, monkeypatch):
    # the wheel's layout: <site-packages>/mav_sat/policies/*.npz
    (tmp_path / "policies" / "beyond").mkdir(parents=True)
    (tmp_path / "policies" / "n4_d.npz").write_bytes(b"x")
    monkeypatch.setattr(shipped.resources, "files", lambda package: tmp_path)
    assert shipped.shipped_policy("n4_d.npz") == tmp_path / "policies" / "n4_d.npz"


def test_a_missing_policy_names_the_ones_there_are(tmp_path, monkeypatch):
    monkeypatch.setattr(shipped.resources, "files", lambda package: tmp_path)
    monkeypatch.setattr(shipped, "REPO_POLICIES", tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="no shipped policies"):
        shipped.shipped_policies_dir()
    (tmp_path / "policies").mkdir()
    (tmp_path / "policies" / "n4_d.npz").write_bytes(b"x")
    with pytest.raises(FileNotFoundError, match=r"no shipped policy 'n9\.npz'.*n4_d\.npz"):
        shipped.shipped_policy("n9.npz")


def test_demo_help_names_no_path_of_this_machine(capsys):
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert str(ROOT) not in text and "shipped policies/n4_d.npz" in text


def test_demo_without_the_recording_extras_flies_without_a_recording(tmp_path, monkeypatch, capsys):
    """The core install has neither rerun-sdk nor numba: the demo flies and says why it records
    nothing (it used to fail after the flight, exit 1). The mission itself is stubbed here."""
    import importlib.util

    import mav_sat.experiments.harness.mission as mission

    seen = {}

    def fake_run_mission(cfg):
        seen["record"] = cfg.record
        return {"per_episode": [{"sitl_f": 40, "sim_f": 43}], "sitl_mean_f": 40.0, "sim_mean_f_flown": 43.0,
                "wall_time_s": 1.0, "outside_area_samples": 0, "handler_exceptions": 0}

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "numba" else real_find_spec(name, *a))
    monkeypatch.setattr(mission, "run_mission", fake_run_mission)
    code = main(["demo", "--seeded", "0", "--out", str(tmp_path / "demo")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert seen["record"] is None
    assert "numba not installed: flying without a recording (pip install 'mav_sat[viz,train]' for one)" in out \
        or "rerun-sdk and numba not installed" in out
