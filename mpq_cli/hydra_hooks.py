"""Every use mpq makes of Hydra's private parts, in one module, each with why.

Hydra 1.3 has no public API for these six things, and ``mpq run`` needs them:

- :func:`args_parser`: Hydra's own command-line parser (``hydra._internal.utils``), so
  pre-flight reads ``-m``, ``--cfg`` and the overrides exactly as ``@hydra.main`` will.
- :func:`split_sweep`: the basic sweeper's expansion of sweep overrides into jobs
  (``BasicSweeper.split_arguments``), so pre-flight checks the jobs Hydra will launch.
- :func:`checked_once`: the sweeper without its second composition of every job
  (``Sweeper.validate_batch_is_legal``), which pre-flight has done already.
- :func:`values_copied` with :class:`CopyingLoader`: Hydra's config loader
  (``hydra._internal.config_loader_impl.ConfigLoaderImpl``) copying jobs that differ from
  an earlier one only by the values of plain ``key=value`` overrides (a seed, a capacity)
  instead of composing them again (:func:`load_copying`, which pre-flight's checks use as
  well), and :func:`compose_ahead`: pre-flight's composition of a job of a sweep that runs
  in its own process, which the sweep then copies instead of composing it once more.
- :func:`mode_known`: ``@hydra.main`` told the run mode (``hydra.mode``) that pre-flight
  read, instead of composing the whole config once more to read it
  (``Hydra.get_mode``).
- :func:`plugins_scanned_once`: Hydra's scan of its plugin packages
  (``Plugins._scan_all_plugins``) made once a process instead of once a job: a launcher's
  worker sets up every job with ``Singleton.set_state``, which scans every ``hydra_plugins``
  module again and runs its code once more.

Each hook checks that the Hydra it meets has what it patches, and otherwise leaves Hydra as
it is. ``tests/test_hydra_hooks.py`` runs against the lowest and the highest Hydra that
``pyproject.toml`` allows (``.ci/run`` installs the lowest for it).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from hydra._internal import hydra as _hydra_app
from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra._internal.utils import (
    detect_calling_file_or_module_from_task_function,
    detect_task_name,
    get_args_parser,
)
from hydra.core.config_loader import ConfigLoader
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override, OverrideType
from hydra.core.plugins import Plugins
from hydra.core.utils import JobRuntime
from hydra.plugins.sweeper import Sweeper
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, read_write

__all__ = ["CopyingLoader", "args_parser", "checked_once", "compose_ahead", "load_copying",
           "mode_known", "plain_seed", "plugins_scanned_once", "scan_plugins_once",
           "split_sweep", "sweep_hydra_overrides", "task_name", "task_overrides",
           "values_copied"]


def args_parser() -> argparse.ArgumentParser:
    """The parser ``@hydra.main`` reads its command line with."""
    return get_args_parser()


def split_sweep(overrides: Sequence[Override]) -> list[list[str]]:
    """The override list of each job a sweep's parsed overrides describe, in Hydra's
    order."""
    batches = BasicSweeper.split_arguments(list(overrides), None)
    return [list(job) for batch in batches for job in batch]


# per process (a joblib worker keeps it across the jobs it runs): the first job composed for
# each set of overrides other than the values of free ones (_free)
_COMPOSED: dict[tuple[Any, ...], DictConfig] = {}


def plain_seed(override: str) -> bool:
    """``seed=<digits>``: a seed override that composes as any integer value does."""
    value = override[5:]
    return override.startswith("seed=") and value.isascii() and value.isdigit()


def task_name(task_function: Any) -> str:
    """The job name ``@hydra.main`` gives ``task_function``'s runs (what a config without
    ``hydra.job.name`` composes to)."""
    return str(detect_task_name(*detect_calling_file_or_module_from_task_function(
        task_function)))


def sweep_hydra_overrides(overrides: Sequence[str], mode: Any) -> list[str]:
    """The Hydra overrides (``hydra.overrides.hydra``) of the sweep ``@hydra.main`` runs for
    ``mpq run -m OVERRIDES`` when the config's ``hydra.mode`` is ``mode``: Hydra adds
    ``hydra.mode=MULTIRUN`` unless the mode is that already (``_run_app``)."""
    tail = [] if mode == RunMode.MULTIRUN else ["hydra.mode=MULTIRUN"]
    return _those(True, [*overrides, *tail])


def task_overrides(overrides: Sequence[str]) -> list[str]:
    """``overrides`` without the Hydra ones: a job's as Hydra's sweeper hands it over."""
    return _those(False, overrides)


def _those(hydra: bool, overrides: Sequence[str]) -> list[str]:
    """The ``overrides`` that are Hydra's own (``hydra=True``) or the others, in order."""
    parsed = OverridesParser.create().parse_overrides(list(overrides))
    return [str(o.input_line) for o in parsed if o.is_hydra_override() == hydra]


def _free(loader: Any, parsed: Sequence[Override]) -> list[int] | None:
    """Where the overrides a copy can take over are: each gives a config key a new plain
    value (``key=value``: no ``+``, ``++`` or ``~``, a number, string, boolean or null, not
    a config group or one of Hydra's own). Hydra applies those to the composed config
    after everything else (``_apply_overrides_to_config``), so two jobs that differ only by
    them compose to the same config but for those values. None where another override
    changes the config itself (a key added, forced or deleted, a list or a dict merged):
    such a job is composed as Hydra composes it."""
    free = []
    for k, o in enumerate(parsed):
        if o.is_hydra_override() or o.package is not None:
            continue
        if loader.repository.group_exists(o.key_or_group):  # the defaults list's part
            continue
        if o.type != OverrideType.CHANGE or o.is_sweep_override():
            return None
        value = o.value()
        if value is not None and not isinstance(value, (str, int, float, bool)):
            return None
        free.append(k)
    return free


def _composed_key(loader: ConfigLoader, config: DictConfig, hydra_overrides: Sequence[str],
                  sweep_overrides: Sequence[str], parsed: Sequence[Override],
                  free: Sequence[int]) -> tuple[Any, ...]:
    """Everything a job's composition (``load_sweep_config``) reads but the values of its
    free overrides (:func:`_free`): the config name and search path, the sweep's Hydra
    overrides, the job's other overrides and its free ones' keys, and what Hydra reads from
    the process (its job name, working directory and the variables of
    ``hydra.job.env_copy``). ``config``: the sweep's, or one of its jobs'."""
    job = config.hydra.job
    shape = tuple(("=", parsed[k].key_or_group) if k in free else o
                  for k, o in enumerate(sweep_overrides))
    return (job.config_name, tuple(repr(e) for e in loader.get_search_path().get_path()),
            tuple(hydra_overrides), shape, JobRuntime.instance().get("name"), os.getcwd(),
            tuple((var, os.environ.get(var)) for var in job.env_copy))


def _copied(first: DictConfig, parsed: Sequence[Override], free: Sequence[int]) -> DictConfig:
    """``first`` (a composed job) with the free overrides of another job applied, and the
    other job's overrides as Hydra records them: the other job, composed."""
    cfg = copy.deepcopy(first)
    task = [o for o in parsed if not o.is_hydra_override()]
    # a composition sets these before it makes anything read-only (hydra.compose makes
    # the hydra node so): the copy is changed with its flags lifted, which are then back
    with read_write(cfg), read_write(cfg.hydra):
        ConfigLoaderImpl._apply_overrides_to_config([parsed[k] for k in free], cfg)
        cfg.hydra.overrides.task = [o.input_line for o in task]
        names = cfg.hydra.job.config.override_dirname
        cfg.hydra.job.override_dirname = get_overrides_dirname(
            overrides=task, kv_sep=names.kv_sep, item_sep=names.item_sep,
            exclude_keys=names.exclude_keys)
    return cfg


def load_copying(loader: Any, key_config: DictConfig, hydra_overrides: Sequence[str],
                 sweep_overrides: Sequence[str], compose: Callable[[], DictConfig]
                 ) -> DictConfig:
    """A job's config: a copy of an earlier job's where only the values of free overrides
    (:func:`_free`) differ, else ``compose()``, kept for the next. ``key_config``: the
    sweep's config, or one of its jobs' (what :func:`_composed_key` reads of it is the
    same in both); ``hydra_overrides``: the sweep's own, composed with every job."""
    parsed = OverridesParser.create().parse_overrides(list(sweep_overrides))
    free = _free(loader, parsed)
    if not free:
        return compose()
    key = _composed_key(loader, key_config, hydra_overrides, sweep_overrides, parsed, free)
    first = _COMPOSED.get(key)
    if first is not None:
        return _copied(first, parsed, free)
    cfg = compose()
    _COMPOSED[key] = copy.deepcopy(cfg)
    return cfg


def compose_ahead(loader: ConfigLoader, config_name: str, hydra_overrides: list[str],
                  sweep_overrides: list[str], job_name: str,
                  key_config: DictConfig) -> DictConfig:
    """A sweep's job composed as Hydra's sweep will compose it (``load_sweep_config`` with
    the sweep's Hydra overrides ``hydra_overrides``, under Hydra's job name ``job_name``),
    or copied from one composed so (:func:`load_copying`), and kept for
    :class:`CopyingLoader`, which then copies it instead of composing it again: for
    pre-flight, when the sweep's jobs run in its own process. ``key_config``: a job of the
    sweep composed already. What it keeps is found only by a composition with all the same
    inputs (:func:`_composed_key`); another one composes as before."""
    runtime = JobRuntime.instance()
    before = runtime.get("name") if "name" in runtime.conf else None
    runtime.set("name", job_name)
    try:
        return load_copying(loader, key_config, hydra_overrides, sweep_overrides,
                            lambda: loader.load_configuration(
                                config_name=config_name,
                                overrides=[*hydra_overrides, *sweep_overrides],
                                run_mode=RunMode.RUN))
    finally:
        if before is not None:
            runtime.set("name", before)


class CopyingLoader(ConfigLoaderImpl):  # type: ignore[misc]
    """``ConfigLoaderImpl`` whose ``load_sweep_config`` copies a job that differs from an
    earlier one only by the values of free overrides (module docstring)."""

    def load_sweep_config(self, master_config: DictConfig,
                          sweep_overrides: list[str]) -> DictConfig:
        def compose() -> DictConfig:
            return super(CopyingLoader, self).load_sweep_config(master_config,
                                                                sweep_overrides)

        cfg = load_copying(self, master_config, list(master_config.hydra.overrides.hydra),
                           sweep_overrides, compose)
        OmegaConf.copy_cache(from_config=master_config, to_config=cfg)
        return cfg


@contextlib.contextmanager
def checked_once() -> Iterator[None]:
    """Hydra's sweeper without its own check of a sweep's jobs. Before it launches a batch,
    Hydra composes every job of it once more to catch composition errors, one after the
    other while no job runs (``Sweeper.validate_batch_is_legal``: 16.7 s of ``capacity``'s
    51 s, 160 jobs). Pre-flight has composed and validated each distinct job already (a
    job that differs only by its seed has its seed checked), so the run skips that."""
    check = Sweeper.__dict__.get("validate_batch_is_legal")
    if check is None:  # another Hydra: leave it as it is
        yield
        return
    Sweeper.validate_batch_is_legal = lambda self, batch: None  # type: ignore[method-assign]
    try:
        yield
    finally:
        Sweeper.validate_batch_is_legal = check  # type: ignore[method-assign]


@contextlib.contextmanager
def values_copied() -> Iterator[None]:
    """Hydra's sweeps with each job that differs from an earlier one only by the values of
    free overrides (:func:`_free`: most sweeps are over seeds and settings' values) copied,
    not composed again (:class:`CopyingLoader`). The loader goes to the launcher's workers
    with each job (pickled by reference to its module), so the copies are made there too."""
    loader = getattr(_hydra_app, "ConfigLoaderImpl", None)
    if loader is None or not issubclass(CopyingLoader, loader):  # another Hydra
        yield
        return
    _hydra_app.ConfigLoaderImpl = CopyingLoader  # type: ignore[misc]
    try:
        yield
    finally:
        _hydra_app.ConfigLoaderImpl = loader  # type: ignore[misc]


@contextlib.contextmanager
def mode_known(mode: Any) -> Iterator[None]:
    """``@hydra.main`` with ``mode`` (the config's ``hydra.mode``: None unless it sets one)
    as what it reads before it runs. Hydra composes the whole config for that one value
    (``Hydra.get_mode``, 0.1-0.2 s of every ``mpq run``); pre-flight composed it
    already, and ``hydra.mode`` comes from the config files and the overrides alone."""
    get_mode = _hydra_app.Hydra.__dict__.get("get_mode")
    if get_mode is None:  # another Hydra: leave it as it is
        yield
        return
    _hydra_app.Hydra.get_mode = lambda self, config_name, overrides: mode  # type: ignore
    try:
        yield
    finally:
        _hydra_app.Hydra.get_mode = get_mode  # type: ignore[method-assign]


# per process: what each scan of plugin packages found (their names and folders: the key)
_SCANNED: dict[tuple[Any, ...], tuple[Any, Any]] = {}


def _scan_kept(scan: Any) -> Any:
    """``Plugins._scan_all_plugins`` that scans each set of packages once a process and then
    answers with what it found (the plugin classes, and the scan's import times)."""
    def _scan_all_plugins(modules: list[Any]) -> tuple[Any, Any]:
        key = tuple((m.__name__, tuple(getattr(m, "__path__", ()))) for m in modules)
        found = _SCANNED.get(key)
        if found is None:
            found = _SCANNED[key] = scan(modules)
        return list(found[0]), found[1]

    _scan_all_plugins.mpq_kept = True  # type: ignore[attr-defined]
    return staticmethod(_scan_all_plugins)


def scan_plugins_once() -> bool:
    """From now on in this process, each scan of Hydra's plugin packages after the first
    gives the classes the first found (:func:`plugins_scanned_once`, for good: a launcher's
    worker). False if this Hydra has no such scan, or it is kept already."""
    scan = Plugins.__dict__.get("_scan_all_plugins")
    if not isinstance(scan, staticmethod) or getattr(scan.__func__, "mpq_kept", False):
        return False
    Plugins._scan_all_plugins = _scan_kept(scan.__func__)  # type: ignore[method-assign]
    return True


@contextlib.contextmanager
def plugins_scanned_once() -> Iterator[None]:
    """Within the block, Hydra scans its plugin packages once. Every job a launcher runs
    starts with ``Singleton.set_state``, which sets Hydra's plugin registry up again: it
    walks every ``hydra_plugins`` package and runs each module's code once more: 25 ms of
    the 100 ms a joblib worker spends on each job of a sweep of short runs (seller table
    runs of 1,000 experiences; D74). Nothing can differ from one scan to the next
    within a process whose packages stay as they are, and a package added to
    ``hydra_plugins``'s folders is scanned afresh. The fork server of
    :mod:`mpq_cli.workers` keeps the scan for good (:func:`scan_plugins_once`), so each
    worker forked from it scans once too."""
    scan = Plugins.__dict__.get("_scan_all_plugins")
    if not scan_plugins_once():  # another Hydra, or kept already (a forked command)
        yield
        return
    try:
        yield
    finally:
        Plugins._scan_all_plugins = scan  # type: ignore[method-assign,assignment]
        _SCANNED.clear()
