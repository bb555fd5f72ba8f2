"""Components from another package: the example plugin in ``examples/mpq-chain`` installed
with pip (into a folder of its own, put on the path of the processes it runs, so this test
session's registry stays the package's), and its own tests run against this mpq. They run
``mpq run`` on its environment and approximator, a sweep and ``mpq report``, and validate
the logs against the closed schemas."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PLUGIN = Path(__file__).resolve().parent.parent / "examples" / "mpq-chain"


def _dist_info(where: Path, name: str, version: str, points: dict[str, str]) -> None:
    """An installed distribution's record in ``where``, as pip writes it: its name, version
    and ``mpq.components`` entry points, for ``importlib.metadata`` to find on the path."""
    info = where / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(
        "[mpq.components]\n" + "".join(f"{k} = {v}\n" for k, v in points.items()))


@pytest.mark.slow  # a pip install and another test session; .ci/run runs the slow tests
def test_a_plugin_package_adds_its_components(tmp_path):
    source = tmp_path / "src"
    shutil.copytree(PLUGIN, source, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                  "__pycache__"))
    target = tmp_path / "site"
    # as a user installs it; offline (no build isolation: the [test] extra has setuptools)
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                          "--no-build-isolation", "--target", str(target), str(source)],
                         capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (str(target), os.environ.get("PYTHONPATH")) if p)}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(source / "tests")], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert " passed" in done.stdout and "skipped" not in done.stdout


def test_the_plugins_source_on_the_path_adds_its_components_to_a_run(tmp_path):
    # the quick form of the test above (which .ci/run runs): the example's own source and
    # entry points, as its pyproject.toml declares them, put on the path without an install
    import tomllib

    project = tomllib.loads((PLUGIN / "pyproject.toml").read_text())["project"]
    _dist_info(tmp_path, project["name"], project["version"],
               project["entry-points"]["mpq.components"])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(PLUGIN / "src")])}
    done = subprocess.run([sys.executable, "-m", "mpq_cli", "run", "env=chain",
                           "approx=linear", "agent.experiences=300", "protocol.eval_every=150",
                           "logger.progress=off", "hydra.run.dir=r"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert (summary["env"], summary["approx"], summary["status"]) == (
        "chain", "linear", "complete")
    assert "value_fraction" in summary["eval"]


def test_a_broken_plugin_is_one_line_and_exit_2(tmp_path):
    _dist_info(tmp_path, "badplug", "0.1", {"oops": "badplug_gone.mod:SPEC"})
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    done = subprocess.run([sys.executable, "-m", "mpq_cli", "run", "env=seller", "logger=off"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr == ("mpq run: error: entry point oops = 'badplug_gone.mod:SPEC' "
                           "(mpq.components, package badplug): cannot be loaded: "
                           "ModuleNotFoundError: No module named 'badplug_gone'\n")
