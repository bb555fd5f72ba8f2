"""The hooks into Hydra's private parts (mpq_cli/hydra_hooks.py), each against the Hydra
installed: ``.ci/run`` runs this file again with the lowest Hydra ``pyproject.toml`` allows."""

from __future__ import annotations

import tomllib
from pathlib import Path

import hydra
import pytest
from packaging.requirements import Requirement


def hydra_requirement() -> Requirement:
    """The ``hydra-core`` requirement of ``pyproject.toml``."""
    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    return next(Requirement(r) for r in project["project"]["dependencies"]
                if Requirement(r).name == "hydra-core")


def lowest_hydra() -> str:
    """The pin of the lowest Hydra ``pyproject.toml`` allows (``hydra-core==1.3.2``)."""
    low = next(s.version for s in hydra_requirement().specifier if s.operator == ">=")
    return f"hydra-core=={low}"


def test_the_installed_hydra_is_one_pyproject_allows():
    assert hydra_requirement().specifier.contains(hydra.__version__)
    assert hydra_requirement().specifier.contains(lowest_hydra().split("==")[1])


def test_pre_flight_reads_the_command_line_as_hydra_does():
    from mpq_cli.hydra_hooks import args_parser

    args = args_parser().parse_args(["-m", "--cfg", "job", "env=seller", "seed=0,1"])
    assert args.multirun and args.cfg == "job" and args.overrides == ["env=seller", "seed=0,1"]


def test_a_sweep_splits_into_hydras_jobs():
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from mpq_cli.hydra_hooks import split_sweep

    parsed = OverridesParser.create().parse_overrides(["env=seller", "approx=moving,table",
                                                       "seed=range(2)"])
    assert split_sweep(parsed) == [
        ["env=seller", "approx=moving", "seed=0"], ["env=seller", "approx=moving", "seed=1"],
        ["env=seller", "approx=table", "seed=0"], ["env=seller", "approx=table", "seed=1"]]


def test_hydras_second_check_of_a_sweep_is_skipped_only_inside_mpq_run():
    # pre-flight composes and validates a sweep's jobs; Hydra's sweeper would compose each
    # one again, serially, before the first job starts
    from hydra.plugins.sweeper import Sweeper

    from mpq_cli.hydra_hooks import checked_once

    original = Sweeper.validate_batch_is_legal
    with checked_once():
        assert Sweeper.validate_batch_is_legal is not original
        assert Sweeper.validate_batch_is_legal(object(), [["no_such_key=1"]]) is None
    assert Sweeper.validate_batch_is_legal is original


@pytest.mark.parametrize("argv, composed", [
    (["experiment=capacity_pendulum", "env.preset=small,big", "approx.capacity=100,4000",
      "seed=0,3,12"], 1),
    (["experiment=worm", "approx=moving,tiles", "seed=1,2", "agent.experiences=100",
      "hydra.job.config.override_dirname.exclude_keys=[seed]"], 2),
    (["env=seller", "approx=moving", "seed=5,05,7", "approx.capacity=300,400"], 1),
    # a group added per job, and values: one composition a group choice
    (["experiment=table4_2", "+batch_setting=b441_x46,b2601_x10", "approx.min_samples=2,6",
      "seed=0,1"], 2),
    # strings and null as values
    (["env=seller", "logger.compression=lz4,zstd", "agent.experiences=null,300"], 1),
    # a key forced in (++) changes the config itself: every job is composed
    (["env=seller", "++agent.alpha=0.3", "seed=0,1"], 0),
])
def test_a_job_copied_for_other_values_is_the_job_composed(argv, composed):
    # mpq run composes the first job of each set of overrides and copies it for the others,
    # which differ only by the values of plain key=value overrides: every copy must be what
    # composing the job would make
    import functools

    from hydra import compose, initialize_config_dir
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from mpq_cli import hydra_hooks
    from mpq_cli.app import CONF_DIR, _jobs
    from mpq_cli.config import register

    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name="mpq"):
        plain = GlobalHydra.instance().config_loader()
        assert type(plain) is ConfigLoaderImpl
        copying = hydra_hooks.CopyingLoader(config_search_path=plain.get_search_path())
        master = plain.load_configuration("config", argv, run_mode=RunMode.MULTIRUN)
        jobs = _jobs(argv, True, "config")
        hydra_hooks._COMPOSED.clear()
        for job in jobs:
            made = copying.load_sweep_config(master, job)
            want = plain.load_sweep_config(master, job)
            assert OmegaConf.to_yaml(made) == OmegaConf.to_yaml(want), job
            assert made.seed == want.seed and type(made.seed) is int
            for node in ("", "hydra", "approx"):
                a, b = (OmegaConf.select(c, node) if node else c for c in (made, want))
                assert [a._get_flag(f) for f in ("struct", "readonly")] == [
                    b._get_flag(f) for f in ("struct", "readonly")], node
        assert len(hydra_hooks._COMPOSED) == composed
        # pre-flight's own checks copy the jobs of one sweep as well (hydra.compose's way)
        hydra_hooks._COMPOSED.clear()
        first = compose("config", overrides=jobs[0], return_hydra_config=True)
        for job in jobs:
            made = hydra_hooks.load_copying(plain, first, [], job, functools.partial(
                compose, "config", overrides=job, return_hydra_config=True))
            want = compose("config", overrides=job, return_hydra_config=True)
            assert OmegaConf.to_yaml(made) == OmegaConf.to_yaml(want), job
            assert made.hydra._get_flag("readonly") == want.hydra._get_flag("readonly")
    assert len(jobs) > composed  # some jobs were copies


def test_the_copying_loader_is_hydras_only_inside_mpq_run():
    from hydra._internal import hydra as hydra_module

    from mpq_cli.hydra_hooks import CopyingLoader, values_copied

    original = hydra_module.ConfigLoaderImpl
    with values_copied():
        assert hydra_module.ConfigLoaderImpl is CopyingLoader
    assert hydra_module.ConfigLoaderImpl is original



@pytest.mark.parametrize("argv", [
    ["env=seller", "agent.experiences=300"],
    ["-m", "experiment=capacity_table"],
    ["hydra.mode=MULTIRUN", "env=gridworld"],
    ["-m", "hydra.mode=RUN", "env=gridworld"],
])
def test_the_mode_pre_flight_reads_is_the_one_hydra_composes_for(argv, tmp_path):
    # mpq run tells @hydra.main the config's hydra.mode instead of its composing the whole
    # config once more to read it (Hydra.get_mode): the two must be the same
    from hydra import initialize_config_dir
    from hydra._internal.hydra import Hydra
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    from mpq_cli import hydra_hooks
    from mpq_cli.app import CONF_DIR, preflight
    from mpq_cli.config import register

    register()
    overrides = [a for a in argv if a != "-m"]
    found = preflight([*argv, f"hydra.run.dir={tmp_path / 'r'}",
                       f"hydra.sweep.dir={tmp_path / 's'}"])
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name="mpq"):
        loader = GlobalHydra.instance().config_loader()
        want = loader.load_configuration("config", overrides, run_mode=RunMode.MULTIRUN,
                                         validate_sweep_overrides=False).hydra.mode
    assert found.mode == want
    original = Hydra.__dict__["get_mode"]
    with hydra_hooks.mode_known(found.mode):
        assert Hydra.get_mode(object(), "config", ["no_such_key=1"]) == want
    assert Hydra.__dict__["get_mode"] is original


def test_a_sweep_in_its_own_process_copies_the_jobs_pre_flight_composed(tmp_path, monkeypatch,
                                                                        capsys):
    # joblib with one job at a time runs a sweep's jobs in its own process: pre-flight's
    # composition of each set of overrides is kept, and the sweep copies it instead of
    # composing it again; every file Hydra writes is what composing would have written
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    from mpq_cli import hydra_hooks, workers
    from mpq_cli.app import main

    composed = []
    plain = ConfigLoaderImpl.load_sweep_config

    def counted(self, master, overrides):
        composed.append(overrides)
        return plain(self, master, overrides)

    monkeypatch.setattr(ConfigLoaderImpl, "load_sweep_config", counted)
    argv = ["-m", "env=gridworld", "agent.experiences=50", "approx=table,moving", "seed=0,1",
            "logger=off", "hydra.launcher.n_jobs=1"]
    hydra_hooks._COMPOSED.clear()
    assert main([*argv, f"hydra.sweep.dir={tmp_path / 'ahead'}"]) == 0
    ahead = list(composed)
    monkeypatch.setattr(workers, "in_process", lambda launcher: False)
    hydra_hooks._COMPOSED.clear()
    composed.clear()
    assert main([*argv, f"hydra.sweep.dir={tmp_path / 'plain'}"]) == 0
    assert len(ahead) == 1 and len(composed) == 2  # the first job's overrides, then each
    files = sorted(p.relative_to(tmp_path / "plain")
                   for p in (tmp_path / "plain").rglob("*.yaml"))
    assert len(files) >= 4 * 4
    for rel in files:
        texts = [(tmp_path / d / rel).read_text().replace(str(tmp_path / d), "DIR")
                 for d in ("ahead", "plain")]
        assert texts[0] == texts[1], rel
    capsys.readouterr()


def test_hydras_plugins_are_scanned_once_a_process_inside_mpq_run(monkeypatch):
    # each job a launcher runs starts with Singleton.set_state, which sets Hydra's plugin
    # registry up afresh: inside mpq run the scan of the plugin packages is made once, and
    # every later registry holds what it found
    from hydra.core.plugins import Plugins
    from hydra.core.singleton import Singleton
    from hydra.plugins.launcher import Launcher

    from mpq_cli import hydra_hooks

    scans = []
    scan = Plugins.__dict__["_scan_all_plugins"].__func__

    def counted(modules):
        scans.append([m.__name__ for m in modules])
        return scan(modules)

    monkeypatch.setattr(Plugins, "_scan_all_plugins", staticmethod(counted))
    counting = Plugins.__dict__["_scan_all_plugins"]
    state = Singleton.get_state()

    def job_state():  # a job's own copy of the state, as a worker unpickles it
        return {**state, "instances": dict(state["instances"])}

    try:
        Singleton.set_state(job_state())
        plain = dict(Plugins.instance().class_name_to_class)
        with hydra_hooks.plugins_scanned_once():
            Singleton.set_state(job_state())
            first = Plugins.instance()
            Singleton.set_state(job_state())
            second = Plugins.instance()
            assert first is not second and len(scans) == 2  # the plain one, then one
            assert second.class_name_to_class == first.class_name_to_class
            assert sorted(first.class_name_to_class) == sorted(plain)
            launchers = second.discover(Launcher)
            assert any(c.__name__ == "JoblibLauncher" for c in launchers), launchers
            assert not hydra_hooks.scan_plugins_once()  # kept already: nothing more
        assert Plugins.__dict__["_scan_all_plugins"] is counting
        Singleton.set_state(job_state())
        Plugins.instance()
        assert len(scans) == 3  # outside mpq run, Hydra's own scan every time
    finally:
        Singleton.set_state(state)


if __name__ == "__main__":  # .ci/run installs this pin to run the file again
    print(lowest_hydra())
