"""The package as pip sees it: what the wheel holds, where the config tree is found, and
(slow) a real wheel installed into a fresh virtual environment and run from an empty
folder."""

from __future__ import annotations

import importlib.resources
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA_PACKAGES = {"mpq_cli.conf": "conf", "mpq_cli.conf.experiment": "experiments"}


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_wheel_lists_every_package_and_the_config_tree():
    tool = _pyproject()["tool"]["setuptools"]
    code = {".".join(p.relative_to(ROOT).parts[:-1]) for p in (ROOT / "mpq_cli").rglob(
        "__init__.py") if "__pycache__" not in p.parts}
    assert set(tool["packages"]) == code | set(DATA_PACKAGES)
    assert tool["package-dir"] == DATA_PACKAGES
    for package, folder in DATA_PACKAGES.items():
        assert (ROOT / folder / "__init__.py").is_file(), package


def test_the_wheel_ships_the_vendored_foxglove_schemas():
    import fnmatch

    patterns = _pyproject()["tool"]["setuptools"]["package-data"]["mpq_cli.log"]
    folder = ROOT / "mpq_cli" / "log"
    files = [p.relative_to(folder).as_posix() for p in (folder / "foxglove_schemas").iterdir()]
    assert "foxglove_schemas/SceneUpdate.json" in files
    for name in files:
        assert any(fnmatch.fnmatch(name, pat) for pat in patterns), name


def test_the_wheel_ships_py_typed():
    assert "py.typed" in _pyproject()["tool"]["setuptools"]["package-data"]["mpq_cli"]
    assert (ROOT / "mpq_cli" / "py.typed").is_file()


def test_the_public_names_load_lazily_and_each_is_its_modules():
    import importlib

    import mpq_cli

    assert mpq_cli.__all__ == ["__version__", *mpq_cli._PUBLIC]  # the literal list agrees
    for name, module in mpq_cli._PUBLIC.items():
        assert getattr(mpq_cli, name) is getattr(importlib.import_module(module), name), name
    with pytest.raises(AttributeError, match="has no attribute 'nothing'"):
        mpq_cli.nothing  # noqa: B018
    # a fresh interpreter: the import itself loads no compiler, physics or numpy
    probe = ("import sys, mpq_cli; print(sorted(m for m in ('numba', 'pymunk', 'numpy', "
             "'hydra') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


def test_the_config_tree_is_found_with_importlib_resources():
    from mpq_cli.app import CONF_DIR

    assert CONF_DIR == Path(str(importlib.resources.files("mpq_cli.conf")))
    assert (CONF_DIR / "config.yaml").is_file()
    experiments = sorted(p.name for p in (ROOT / "experiments").glob("*.yaml"))
    assert sorted(p.name for p in (CONF_DIR / "experiment").glob("*.yaml")) == experiments
    assert experiments


def test_python_dash_m_is_the_console_script():
    proc = subprocess.run([sys.executable, "-m", "mpq_cli", "--version"], capture_output=True,
                          text=True, timeout=60, cwd=ROOT.parent)
    assert proc.returncode == 0 and proc.stdout.startswith("mpq "), proc.stderr


@pytest.mark.slow
def test_a_wheel_installed_in_a_fresh_venv_runs_from_an_empty_folder(tmp_path):
    t0 = time.perf_counter()
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels),
                    str(ROOT)], check=True, timeout=600)
    (wheel,) = wheels.glob("mpq-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheel)], check=True,
                   timeout=1800)
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    for args in (["run", "env=seller", "approx=table", "logger=off"],
                 ["run", "-m", "experiment=table4_1", "seed=0"]):
        proc = subprocess.run([str(venv / "bin" / "mpq"), *args], cwd=empty, env=env,
                              capture_output=True, text=True, timeout=1200)
        assert proc.returncode == 0, (args, proc.stderr[-3000:])
        assert "complete in" in proc.stderr, proc.stderr[-3000:]
    sweeps = list((empty / "results" / "sweeps").rglob("summary.json"))
    assert len(sweeps) == 12  # 4 methods (table, batch, moving, tiles) x 3 protocols, a seed
    # the installed package, not this checkout, did the work
    where = subprocess.run([str(py), "-c", "import mpq_cli; print(mpq_cli.__file__)"],
                           cwd=empty, env=env, capture_output=True, text=True, check=True)
    assert str(venv) in where.stdout
    print(f"wheel, venv, install and both runs: {time.perf_counter() - t0:.0f} s")


def test_an_unwritable_package_folder_caches_kernels_in_the_users_folder(monkeypatch,
                                                                         tmp_path):
    # numba's own fallback, checked on one of our kernels: when the folder beside the source
    # refuses a file, the cache goes to the user's cache folder (XDG_CACHE_HOME here)
    from numba.core import caching

    from mpq_cli.approx import table

    def refuse(self):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(caching.InTreeCacheLocator, "ensure_cache_path", refuse)
    locator = caching.CompileResultCacheImpl(table._q_learning.py_func).locator
    assert isinstance(locator, caching.UserWideCacheLocator)
    assert locator.get_cache_path().startswith(str(tmp_path / "numba"))
