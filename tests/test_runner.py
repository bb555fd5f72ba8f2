"""``run(cfg, dir)`` end to end: every env x approximator pair that makes sense, the files a
run directory holds, reproducibility, and never overwriting a run."""

from __future__ import annotations

import functools
import json

import pytest
import yaml
from mcap.reader import make_reader

from mpq_cli import registry as R
from mpq_cli.config import ConfigError
from mpq_cli.protocols import seller as seller_protocol
from mpq_cli.runner import RunDirError, run

# Every registered env with every registered approximator, on the registry's smoke overrides
# (small budgets), through the real protocol.
SMALL = {name: list(spec.smoke) for name, spec in R.ENVS.items()}
APPROX = {name: list(spec.smoke) for name, spec in R.APPROXES.items()}
# conf/tuning/<env>_lspi.yaml: the basis each problem gets by default
LSPI_BASIS = {"seller": "polynomial", "pendulum": "pendulum", "worm": "tabular",
              "gridworld": "tabular", "gym": "rbf"}


def overrides(env: str, approx: str, *more: str) -> list[str]:
    out = [f"env={env}", f"approx={approx}", *SMALL[env], *APPROX[approx], *more,
           "logger.progress=off"]
    return out


def messages(path, topic):
    with open(path, "rb") as fh:
        return [json.loads(m.data) for _, ch, m in make_reader(fh).iter_messages()
                if ch.topic == topic]


@pytest.mark.parametrize("approx", list(APPROX))
@pytest.mark.parametrize("env", list(SMALL))
def test_every_env_and_approximator_runs_end_to_end(compose_run, tmp_path, env, approx):
    summary = run(compose_run(*overrides(env, approx)), tmp_path / "run")
    d = tmp_path / "run"
    assert sorted(p.name for p in d.iterdir()) == ["config.yaml", "run.log", "run.mcap",
                                                   "summary.json"]
    on_disk = json.loads((d / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(summary))
    assert on_disk["status"] == "complete"
    assert (on_disk["env"], on_disk["approx"], on_disk["seed"]) == (env, approx, 0)
    budget = int(next(o for o in SMALL[env] if o.startswith("agent.experiences")).split("=")[1])
    if env == "pendulum":
        assert 0 < on_disk["experiences"] <= budget
        assert on_disk["experiences"] % 108 == 0 or on_disk["experiences"] == budget
    else:
        assert on_disk["experiences"] == budget
    assert R.ENVS[env].headline in on_disk["eval"]
    assert on_disk["tuples_max"] >= on_disk["tuples_final"] >= 1
    assert on_disk["wall_time_s"] > 0
    # every experience is on /experience, in order, and the evaluations on /eval
    every = yaml.safe_load((d / "config.yaml").read_text())["logger"]["every"]
    assert every == (1000 if (env, approx) == ("pendulum", "lspi") else 1)  # conf/tuning
    exp = messages(d / "run.mcap", "/experience")
    assert [m["index"] for m in exp] == list(range(0, on_disk["experiences"], every))
    evals = [m for m in messages(d / "run.mcap", "/eval") if "trajectories" not in m]
    assert [m["index"] for m in evals] == [h["index"] for h in on_disk["history"]]
    assert messages(d / "run.mcap", "/approx/snapshot")  # at least the final one


def test_summary_has_the_stable_fields(compose_run, tmp_path):
    s = run(compose_run(*overrides("pendulum", "moving")), tmp_path / "r")
    for key in ("env", "approx", "seed", "experiences", "tuples_max", "wall_time_s", "status",
                "eval"):
        assert key in s
    assert set(s["eval"]) >= {"balance_steps", "solved_after"}
    assert s["eval"]["balance_steps"] <= 50


def test_worm_summary_has_the_variants(compose_run, tmp_path):
    s = run(compose_run(*overrides("worm", "table")), tmp_path / "r")
    assert {"speed", "speed_minus_x", "speed_circle", "reference_speed"} <= set(s["eval"])
    assert len(s["eval"]["reference_gaits"]) == 10
    final = [m for m in messages(tmp_path / "r" / "run.mcap", "/eval") if "trajectories" in m]
    assert set(final[0]["trajectories"]) == {"x", "minus_x", "circle"}


def test_same_seed_same_run_other_seed_other_run(compose_run, tmp_path):
    ov = overrides("seller", "moving", "logger.time_source=index")
    a = run(compose_run(*ov), tmp_path / "a")
    b = run(compose_run(*ov), tmp_path / "b")
    run(compose_run(*ov, "seed=1"), tmp_path / "c")
    assert a["eval"] == b["eval"] and a["history"] == b["history"]
    ea, eb = (messages(tmp_path / x / "run.mcap", "/experience") for x in "ab")
    assert ea == eb
    assert messages(tmp_path / "c" / "run.mcap", "/experience") != ea


def test_pendulum_and_worm_reproduce_too(compose_run, tmp_path):
    for env in ("pendulum", "worm"):
        ov = overrides(env, "moving")
        a = run(compose_run(*ov), tmp_path / f"{env}a")
        b = run(compose_run(*ov), tmp_path / f"{env}b")
        assert a["eval"] == b["eval"]
        assert (messages(tmp_path / f"{env}a" / "run.mcap", "/experience")
                == messages(tmp_path / f"{env}b" / "run.mcap", "/experience"))


@pytest.mark.parametrize("env", list(LSPI_BASIS))  # the package's problems and their files
def test_lspi_gets_a_basis_that_fits_each_problem(compose_run, env):
    from mpq_cli.config import validate

    assert validate(compose_run(*overrides(env, "lspi"))).approx.basis == LSPI_BASIS[env]


def test_an_lstdq_system_too_big_for_memory_is_refused_with_its_size(compose_run, tmp_path,
                                                                    monkeypatch):
    from mpq_cli.approx import base

    monkeypatch.setattr(base, "available_memory", lambda: 2**30)  # 1 GB free
    cfg = compose_run(*overrides("seller", "lspi", "approx.basis=tabular"))
    with pytest.raises(ConfigError, match=r"^approx.basis: basis 'tabular' makes an LSTDQ "
                       r"system of 10,201 features .* about 2.33 GB, more than the "
                       r"1.00 GB available"):
        run(cfg, tmp_path / "r")
    assert not (tmp_path / "r").exists()
    monkeypatch.setattr(base, "available_memory", lambda: 2**40)
    run(compose_run(*overrides("seller", "lspi", "approx.basis=polynomial")), tmp_path / "p")


def test_a_capacity_beyond_the_grid_is_said_and_changes_nothing(compose_run, tmp_path):
    ov = overrides("seller", "moving", "logger=off")
    at_grid = run(compose_run(*ov, "approx.capacity=10201"), tmp_path / "grid")
    beyond = run(compose_run(*ov, "approx.capacity=1000000"), tmp_path / "beyond")
    for key in ("experiences", "tuples_max", "eval", "history"):
        assert at_grid[key] == beyond[key], key
    assert "approx.capacity: 1,000,000 is more than the grid's 10,201 points, where " \
           "prototypes sit: the tree is sized for 10,201" in (tmp_path / "beyond" /
                                                              "run.log").read_text()
    assert "more than the grid" not in (tmp_path / "grid" / "run.log").read_text()


# each key that sizes a model or a table, on a machine with little memory free
TOO_BIG = [
    (["approx.capacity=1000000", "env.price_step=0.1"], 2**28,
     r"^approx.capacity: capacity 1,000,000 makes a tree of 1,000,000 prototypes that needs "
     r"about 0\.\d\d GB, more than the 0.25 GB available; choose a smaller capacity$"),
    (["approx=batch", "approx.leaf=interpolated", "approx.hybrid_capacity=1000000",
      "env.price_step=0.1"], 2**28, r"^approx.hybrid_capacity: hybrid_capacity 1,000,000 "),
    (["approx=batch", "approx.batch_size=1000000"], 2**28,
     r"^approx.batch_size: 1,000,000 stores 1,000,000 experiences at once, which needs "),
    (["env.price_step=0.25"], 2**20, r"^env.price_step: price_step 0.25 makes 401 prices"),
]


@pytest.mark.parametrize("more, free, message", TOO_BIG)
def test_a_model_too_big_for_memory_is_refused_before_it_is_made(compose_run, monkeypatch,
                                                                  more, free, message):
    from mpq_cli.approx import base
    from mpq_cli.config import validate
    from mpq_cli.runner import build

    monkeypatch.setattr(base, "available_memory", lambda: free)
    with pytest.raises(ConfigError, match=message):
        build(validate(compose_run("env=seller", *more)))


def test_a_table_too_big_for_memory_is_refused(compose_run, monkeypatch):
    from mpq_cli.approx import base
    from mpq_cli.config import validate
    from mpq_cli.runner import build

    monkeypatch.setattr(base, "available_memory", lambda: 2**24)  # 16 MB
    cfg = compose_run("env=pendulum", "approx=table", "env.angle_bins=1001",
                      "env.velocity_bins=1001")  # 3,012,012 cells, 24 MB
    with pytest.raises(ConfigError, match=r"^approx: the table of the grid's 3,012,012 points "
                       r"needs about 0.02 GB, more than the 0.02 GB available; choose a "
                       r"coarser grid"):
        build(validate(cfg))


TIMING = ("started", "finished", "wall_time_s")


@pytest.mark.parametrize("approx", ["table", "moving", "batch"])
def test_seller_blocks_log_what_one_experience_at_a_time_logs(compose_run, tmp_path,
                                                              monkeypatch, approx):
    ov = overrides("seller", approx, "agent.experiences=1500", "protocol.eval_every=500",
                   "logger.every=3", "logger.stats_every=70", "logger.snapshot_every=300",
                   "logger.time_source=index")
    blocks = run(compose_run(*ov), tmp_path / "blocks")
    monkeypatch.setattr(seller_protocol, "run_seller",
                        functools.partial(seller_protocol.run_seller, blocks=False))
    one = run(compose_run(*ov), tmp_path / "one")
    assert ({k: v for k, v in blocks.items() if k not in TIMING}
            == {k: v for k, v in one.items() if k not in TIMING})
    for topic in ("/experience", "/approx/stats", "/approx/snapshot", "/eval"):
        got = messages(tmp_path / "blocks" / "run.mcap", topic)
        assert got == messages(tmp_path / "one" / "run.mcap", topic), topic
        assert got
    assert len(messages(tmp_path / "one" / "run.mcap", "/approx/stats")) >= 1500 // 70


def test_a_run_never_overwrites_another(compose_run, tmp_path):
    cfg = compose_run(*overrides("gridworld", "table"))
    run(cfg, tmp_path / "r")
    before = (tmp_path / "r" / "summary.json").read_bytes()
    with pytest.raises(RunDirError, match="never overwritten"):
        run(cfg, tmp_path / "r")
    assert (tmp_path / "r" / "summary.json").read_bytes() == before


def test_thinning_and_logging_off(compose_run, tmp_path):
    run(compose_run(*overrides("seller", "table", "logger.every=10")), tmp_path / "thin")
    exp = messages(tmp_path / "thin" / "run.mcap", "/experience")
    assert [m["index"] for m in exp] == list(range(0, 300, 10))
    run(compose_run(*overrides("seller", "table", "logger=off")), tmp_path / "off")
    assert not (tmp_path / "off" / "run.mcap").exists()
    assert json.loads((tmp_path / "off" / "summary.json").read_text())["status"] == "complete"


@pytest.mark.parametrize(("writer", "cap", "helper"), [
    ("auto", "2", True), ("auto", "1", False),  # a core to spare, and none
    ("process", "1", True), ("inline", "2", False)])  # what is asked for, either way
def test_the_log_has_a_helper_process_where_a_core_is_spare(compose_run, tmp_path,
                                                              monkeypatch, writer, cap, helper):
    import mpq_cli.workers as W
    from mpq_cli.log import process_writer

    monkeypatch.setattr(W, "usable_cores", lambda: 2)
    monkeypatch.setenv("OMP_NUM_THREADS", cap)
    started = []
    original = process_writer.ProcessRunLog.__init__

    def spy(self, *args, **kwargs):
        started.append(True)
        original(self, *args, **kwargs)

    monkeypatch.setattr(process_writer.ProcessRunLog, "__init__", spy)
    run(compose_run(*overrides("seller", "table", f"logger.writer={writer}")), tmp_path / "r")
    assert bool(started) is helper
    assert [m["index"] for m in messages(tmp_path / "r" / "run.mcap", "/experience")] == \
        list(range(300))


def test_a_bad_config_writes_nothing(compose_run, tmp_path):
    with pytest.raises(ConfigError):
        run(compose_run(*overrides("pendulum", "moving", "approx.capacity=4")), tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_the_experience_message_matches_what_was_learned(compose_run, tmp_path):
    run(compose_run(*overrides("gridworld", "table")), tmp_path / "r")
    exp = messages(tmp_path / "r" / "run.mcap", "/experience")
    first = exp[0]
    assert first["s"] == [12.0] and first["episode"] == 0  # every episode starts at A
    assert set(first) == {"index", "episode", "s", "a", "r", "s_next", "terminal", "delta",
                          "applied"}
    ends = [m for m in exp if m["terminal"]]
    assert ends and all(m["r"] in (8.0, -8.0) for m in ends)


def test_progress_bar_on_and_off(compose_run, tmp_path, capsys):
    run(compose_run(*overrides("seller", "table")[:-1], "logger.progress=on"), tmp_path / "on")
    shown = capsys.readouterr().err
    assert "seller/table seed 0" in shown and "300/300" in shown and "cells=10201" in shown
    assert "eval=fraction_of_best=" in shown
    # "auto" shows nothing when stderr is not a terminal (as under pytest)
    run(compose_run(*overrides("seller", "table")[:-1], "logger.progress=auto"),
        tmp_path / "auto")
    assert "300/300" not in capsys.readouterr().err


def test_a_batch_learner_gets_whole_batches(compose_run, tmp_path):
    s = run(compose_run("env=seller", "approx=batch", "approx.batch_size=120",
                        "approx.extra_iterations=2", "approx.sweeps=2", "logger=off",
                        "logger.progress=off"), tmp_path / "r")
    assert s["experiences"] == 360  # 120 x (1 + 2), not the protocol's 10,800
    s = run(compose_run("env=seller", "approx=batch", "approx.batch_size=120",
                        "agent.experiences=200", "approx.sweeps=2", "logger=off",
                        "logger.progress=off"), tmp_path / "given")
    assert s["experiences"] == 200  # an explicit budget wins


def test_a_batch_learners_budget_is_said_at_the_start_of_its_run(compose_run, tmp_path):
    ov = ("env=seller", "approx=batch", "approx.batch_size=120", "approx.sweeps=2",
          "logger=off", "logger.progress=off")
    run(compose_run(*ov, "approx.extra_iterations=2"), tmp_path / "whole")
    first = (tmp_path / "whole" / "run.log").read_text().splitlines()[0]
    assert ("INFO mpq_cli.approx.batch_tree: approx=batch: budget 360 experiences, 3 whole "
            "batches of 120 (approx.batch_size x (1 + approx.extra_iterations)), instead of "
            "the protocol's own 10,800") in first
    s = run(compose_run(*ov, "agent.experiences=300"), tmp_path / "part")
    assert s["experiences"] == 300
    first = (tmp_path / "part" / "run.log").read_text().splitlines()[0]
    assert ("WARNING mpq_cli.approx.batch_tree: approx=batch: the budget of 300 experiences "
            "(agent.experiences) is 2 whole batches of 120 and a partial one of 60") in first


def test_a_prototype_budget_reads_as_kept(compose_run, tmp_path, capsys):
    s = run(compose_run(*overrides("seller", "moving")[:-1], "approx.capacity=20",
                        "logger.progress=on"), tmp_path / "r")
    assert s["tuples_max"] == 21  # the thesis's count: 20 prototypes + the experience in hand
    last = (tmp_path / "r" / "run.log").read_text().splitlines()[-1]
    assert "300 experiences, at most 20 prototypes (+1 experience in hand = 21 tuples)" in last
    assert "prototypes=20" in capsys.readouterr().err  # the progress bar
    s = run(compose_run(*overrides("seller", "batch"), "logger=off"), tmp_path / "b")
    last = (tmp_path / "b" / "run.log").read_text().splitlines()[-1]
    assert f"at most {s['tuples_max']:,} tuples (stored experiences and the trees'" in last


def test_a_batch_learners_grid_is_its_batch(compose_run, tmp_path):
    s = run(compose_run("env=seller", "approx=batch", "protocol.sampling=grid",
                        "approx.batch_size=441", "approx.extra_iterations=1",
                        "approx.sweeps=2", "logger.progress=off"), tmp_path / "r")
    assert s["experiences"] == 882
    pairs = {(m["s"][0], m["a"][0]) for m in messages(tmp_path / "r" / "run.mcap",
                                                                "/experience")}
    assert pairs == {(float(c), float(o)) for c in range(0, 101, 5) for o in range(0, 101, 5)}
    assert yaml.safe_load((tmp_path / "r" / "config.yaml").read_text())["protocol"][
        "grid_step"] is None  # the config keeps what was asked; the step follows the batch


def test_a_batch_that_is_no_grid_is_a_config_error(compose_run, tmp_path):
    with pytest.raises(ConfigError, match=r"^approx.batch_size: 1000 is not .*grid_step"):
        run(compose_run("env=seller", "approx=batch", "protocol.sampling=grid",
                        "approx.batch_size=1000", "logger=off"), tmp_path / "r")
    with pytest.raises(ConfigError,
                       match=r"^protocol.grid_step: must divide the 100 price steps"):
        run(compose_run("env=seller", "approx=table", "protocol.sampling=grid",
                        "protocol.grid_step=3", "logger=off"), tmp_path / "t")
    assert not (tmp_path / "r").exists() and not (tmp_path / "t").exists()


def test_a_batch_learner_is_evaluated_at_batch_boundaries(compose_run, tmp_path):
    s = run(compose_run("env=seller", "approx=batch", "approx.batch_size=100",
                        "approx.extra_iterations=4", "approx.sweeps=2",
                        "protocol.eval_every=150", "logger=off", "logger.progress=off"),
            tmp_path / "r")
    assert [h["index"] for h in s["history"]] == [200, 400, 500]  # never inside a batch
    t = run(compose_run("env=seller", "approx=table", "agent.experiences=500",
                        "protocol.eval_every=150", "logger=off", "logger.progress=off"),
            tmp_path / "t")
    assert [h["index"] for h in t["history"]] == [150, 300, 450, 500]


# conf/tuning/<env>_tiles.yaml: tile widths that fit each problem (docs/decisions.md D47)
TILES = {"seller": 25, "worm": 10}


@pytest.mark.parametrize("env", list(SMALL))
def test_tile_coding_gets_the_tile_width_of_each_problem(compose_run, env):
    from mpq_cli.config import validate

    assert validate(compose_run(*overrides(env, "tiles"))).approx.tiles == TILES.get(env, 8)
