"""Hydra's config loader with a shortcut for sweeps over seeds (``mpq run -m``).

Hydra composes every job of a sweep from the config files again, about 80 ms a job, in the
launcher's workers. Most of our sweeps are over seeds: a job that differs from one composed
before in the same process only by its ``seed=`` value is that job's config, copied (about
4 ms), with the seed override applied again and the two fields that name the overrides
(``hydra.overrides.task``, ``hydra.job.override_dirname``) made as composing it would
make them. ``tests/test_app.py`` checks the copies against compositions.
"""

from __future__ import annotations

import copy
from typing import Any

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

__all__ = ["SeedCopyingLoader", "plain_seed"]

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
