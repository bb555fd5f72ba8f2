"""The install-time compile (issue 14): ``mpq_cli._warmup`` makes every compiled call that runs
make, so the cache it fills holds each signature a first run asks for."""

from __future__ import annotations

import sys

from numba.core.dispatcher import Dispatcher

from mpq_cli import registry as R
from mpq_cli._warmup import warm_up
from mpq_cli.runner import run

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
