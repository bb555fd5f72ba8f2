"""Shared hypothesis settings.

``HYPOTHESIS_PROFILE=thorough python -m pytest tests`` runs the property tests with many more
examples; the ``default`` profile keeps the whole suite quick. Compiled kernels make the first
call slow, so no per-example deadline is set.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

_COMMON = dict(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.register_profile("default", max_examples=100, **_COMMON)
settings.register_profile("thorough", max_examples=1000, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


# ------------------------------------------------------------------------ composing run configs
from collections.abc import Callable, Iterator  # noqa: E402

import pytest  # noqa: E402
from omegaconf import DictConfig  # noqa: E402


@pytest.fixture
def compose_run() -> Iterator[Callable[..., DictConfig]]:
    """``compose_run("env=seller", ...)``: the config ``mpq run env=seller ...`` would run."""
    from hydra import compose, initialize_config_dir

    from mpq_cli.app import CONF_DIR
    from mpq_cli.config import register

    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name="test"):
        yield lambda *overrides: compose("config", overrides=list(overrides))


@pytest.fixture(autouse=True)
def _logging_restored() -> Iterator[None]:
    """The logging handlers as they were before the test: ``mpq run`` called in-process
    lets Hydra install handlers on the test's captured stderr, which is closed after it."""
    import logging

    loggers = [logging.getLogger()] + [logging.getLogger(n) for n in ("hydra", "mpq_cli")]
    saved = [(lg, list(lg.handlers), lg.level) for lg in loggers]
    yield
    for lg, handlers, level in saved:
        lg.handlers[:] = handlers
        lg.setLevel(level)


@pytest.fixture(autouse=True, scope="session")
def _report_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The report's cache (``mpq_cli/report/cache.py``) in one folder of this test session,
    shared by its xdist workers and the commands the tests start, instead of the user's: a
    report computes the capacity oracle once, not once a test."""
    from mpq_cli.report.cache import CACHE_ENV

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    with pytest.MonkeyPatch.context() as patch:  # the session's own, undone at its end
        patch.setenv(CACHE_ENV, str(root / "mpq-cache"))
        yield
