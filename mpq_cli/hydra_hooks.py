"""Every use mpq makes of Hydra's private parts, in one module, each with why.

Hydra 1.3 has no public API for these five things, and ``mpq run`` needs them:

- :func:`args_parser`: Hydra's own command-line parser (``hydra._internal.utils``), so
  pre-flight reads ``-m``, ``--cfg`` and the overrides exactly as ``@hydra.main`` will.
- :func:`split_sweep`: the basic sweeper's expansion of sweep overrides into jobs
  (``BasicSweeper.split_arguments``), so pre-flight checks the jobs Hydra will launch.
- :func:`checked_once`: the sweeper without its second composition of every job
  (``Sweeper.validate_batch_is_legal``), which pre-flight has done already.
- :func:`seeds_copied` with :class:`SeedCopyingLoader`: Hydra's config loader
  (``hydra._internal.config_loader_impl.ConfigLoaderImpl``) copying jobs that differ only by
  their seed instead of composing them again.
- :func:`mode_known`: ``@hydra.main`` told the run mode (``hydra.mode``) that pre-flight
  read, instead of composing the whole config once more to read it
  (``Hydra.get_mode``).

Each hook checks that the Hydra it meets has what it patches, and otherwise leaves Hydra as
it is. ``tests/test_hydra_hooks.py`` runs against the lowest and the highest Hydra that
``pyproject.toml`` allows (``.ci/run`` installs the lowest for it).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
from collections.abc import Iterator, Sequence
from typing import Any

from hydra._internal import hydra as _hydra_app
from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra._internal.utils import get_args_parser
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from hydra.plugins.sweeper import Sweeper
from omegaconf import DictConfig, OmegaConf

__all__ = ["SeedCopyingLoader", "args_parser", "checked_once", "mode_known", "plain_seed",
           "seeds_copied", "split_sweep"]


def args_parser() -> argparse.ArgumentParser:
    """The parser ``@hydra.main`` reads its command line with."""
    return get_args_parser()


def split_sweep(overrides: Sequence[Override]) -> list[list[str]]:
    """The override list of each job a sweep's parsed overrides describe, in Hydra's
    order."""
    batches = BasicSweeper.split_arguments(list(overrides), None)
    return [list(job) for batch in batches for job in batch]


# per process (a joblib worker keeps it across the jobs it runs): the first job composed for
# each set of overrides other than the seed
_COMPOSED: dict[tuple[Any, ...], DictConfig] = {}


def plain_seed(override: str) -> bool:
    """``seed=<digits>``: a seed override that composes as any integer value does."""
    value = override[5:]
    return override.startswith("seed=") and value.isascii() and value.isdigit()


class SeedCopyingLoader(ConfigLoaderImpl):  # type: ignore[misc]
    """``ConfigLoaderImpl`` whose ``load_sweep_config`` copies a job that differs from an
    earlier one only by a plain seed (module docstring)."""

    def load_sweep_config(self, master_config: DictConfig,
                          sweep_overrides: list[str]) -> DictConfig:
        seeds = [k for k, o in enumerate(sweep_overrides) if o.startswith("seed=")]
        if len(seeds) != 1 or not plain_seed(sweep_overrides[seeds[0]]):
            return super().load_sweep_config(master_config, sweep_overrides)
        k = seeds[0]
        key = (master_config.hydra.job.config_name,
               tuple(repr(e) for e in self.get_search_path().get_path()),
               tuple(master_config.hydra.overrides.hydra),
               tuple(sweep_overrides[:k]), tuple(sweep_overrides[k + 1:]))
        first = _COMPOSED.get(key)
        if first is None:
            cfg = super().load_sweep_config(master_config, sweep_overrides)
            _COMPOSED[key] = copy.deepcopy(cfg)
            return cfg
        cfg = copy.deepcopy(first)
        parser = OverridesParser.create()
        ConfigLoaderImpl._apply_overrides_to_config(
            parser.parse_overrides([sweep_overrides[k]]), cfg)
        task = list(cfg.hydra.overrides.task)
        task[next(j for j, o in enumerate(task) if o.startswith("seed="))] = sweep_overrides[k]
        cfg.hydra.overrides.task = task
        names = cfg.hydra.job.config.override_dirname
        cfg.hydra.job.override_dirname = get_overrides_dirname(
            overrides=parser.parse_overrides(task), kv_sep=names.kv_sep,
            item_sep=names.item_sep, exclude_keys=names.exclude_keys)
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
def seeds_copied() -> Iterator[None]:
    """Hydra's sweeps with each job that differs from an earlier one only by its seed
    copied, not composed again (:class:`SeedCopyingLoader`). The
    loader goes to the launcher's workers with each job (pickled by reference to its
    module), so the copies are made there too."""
    loader = getattr(_hydra_app, "ConfigLoaderImpl", None)
    if loader is None or not issubclass(SeedCopyingLoader, loader):  # another Hydra
        yield
        return
    _hydra_app.ConfigLoaderImpl = SeedCopyingLoader  # type: ignore[misc]
    try:
        yield
    finally:
        _hydra_app.ConfigLoaderImpl = loader  # type: ignore[misc]


@contextlib.contextmanager
def mode_known(mode: Any) -> Iterator[None]:
    """``@hydra.main`` with ``mode`` (the config's ``hydra.mode``: None unless it sets one)
    as what it reads before it runs. Hydra composes the whole config for that one value
    (``Hydra.get_mode``, about 0.45 s of every ``mpq run``); pre-flight composed it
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
