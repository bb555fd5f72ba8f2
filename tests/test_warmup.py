"""The install-time compile (issue 14): ``mpq_cli._warmup`` makes every compiled call that runs
make, so the cache the build backend fills holds each signature a first run asks for; and
the backend asks pip for the packages the warm-up imports."""

from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path

import pytest
from numba.core.dispatcher import Dispatcher

from mpq_cli import registry as R
from mpq_cli._warmup import warm_up
from mpq_cli.runner import run

ROOT = Path(__file__).resolve().parents[1]
# the approximators with compiled kernels (lspi and tiles are numpy only)
COMPILED_APPROX = ("moving", "table", "batch")


def _overloads() -> set[tuple[str, str, str]]:
    """Every (module, kernel, signature) our modules' dispatchers hold in this process."""
    out = set()
    for name, module in list(sys.modules.items()):
        if not name.startswith("mpq_cli."):
            continue
        for attr, obj in vars(module).items():
            if isinstance(obj, Dispatcher):
                out |= {(name, attr, str(sig)) for sig in obj.overloads}
    return out


def test_runs_make_no_compiled_call_the_warm_up_does_not(compose_run, tmp_path):
    # After warm_up() a call with the same types finds its machine code in memory; any other
    # call adds an overload, compiled or loaded, that a first run after install would compile.
    warm_up()
    before = _overloads()
    for env, spec in R.ENVS.items():
        for approx in COMPILED_APPROX:
            run(compose_run(f"env={env}", f"approx={approx}", *spec.smoke,
                            *R.APPROXES[approx].smoke, "logger.progress=off"),
                tmp_path / f"{env}_{approx}")
    assert _overloads() - before == set()


def _backend():
    spec = importlib.util.spec_from_file_location("mpq_backend", ROOT / "_build" /
                                                  "mpq_backend.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_backend_is_the_build_backend_and_asks_for_what_the_warm_up_imports(monkeypatch):
    system = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]
    assert (system["build-backend"], system["backend-path"]) == ("mpq_backend", ["_build"])
    backend = _backend()
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    wanted = backend._warmup_requirements()
    assert {d.split(">")[0] for d in wanted} == {"numpy", "numba", "gymnasium"}
    assert set(wanted) <= set(deps)
    # setuptools' own answer (which runs egg_info in the checkout) is beside the point here
    for hook in ("get_requires_for_build_editable", "get_requires_for_build_wheel"):
        monkeypatch.setattr(backend._setuptools, hook, lambda config_settings=None: ["wheel"])
    assert backend.get_requires_for_build_editable() == ["wheel", *wanted]
    assert backend.get_requires_for_build_wheel() == ["wheel", *wanted]
    monkeypatch.setenv("MPQ_PRECOMPILE", "0")
    assert backend.get_requires_for_build_editable() == ["wheel"]
    assert backend.get_requires_for_build_wheel() == ["wheel"]


@pytest.mark.parametrize("value, on", [("1", True), ("", True), ("0", False), ("off", False)])
def test_mpq_precompile_switches_the_warm_up(monkeypatch, value, on):
    monkeypatch.setenv("MPQ_PRECOMPILE", value)
    assert _backend()._enabled() is on
