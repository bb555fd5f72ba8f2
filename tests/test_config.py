"""Structured configs: every composed config validates to typed settings, and a bad value is
a one-line ConfigError naming its key."""

from __future__ import annotations

from dataclasses import asdict

import pytest
from omegaconf import OmegaConf

from mpq_cli.agent import AgentConfig
from mpq_cli.approx.moving import MovingConfig
from mpq_cli.config import ConfigError, validate
from mpq_cli.runner import build

ENVS = ["seller", "pendulum", "worm", "gridworld", "gym"]


@pytest.mark.parametrize("env", ENVS)
def test_each_env_composes_with_its_own_protocol_and_agent(compose_run, env):
    s = validate(compose_run(f"env={env}"))
    assert s.env_name == env and s.protocol.name == env
    assert isinstance(s.agent, AgentConfig)
    assert s.approx_name == "moving" and isinstance(s.approx, MovingConfig)


def test_defaults_are_the_documented_ones(compose_run):
    s = validate(compose_run())
    assert (s.env_name, s.approx_name, s.seed) == ("pendulum", "moving", 0)
    seller = validate(compose_run("env=seller"))
    assert (seller.agent.alpha, seller.agent.gamma) == (1.0, 0.7)  # docs/decisions.md D27
    assert build(validate(compose_run("env=seller"))).budget == 10_800
    assert build(validate(compose_run("env=worm"))).budget == 25_000


def test_stable_overrides_reach_the_settings(compose_run):
    s = validate(compose_run("env=seller", "approx=table", "seed=7", "agent.alpha=0.25",
                             "agent.gamma=0.9", "agent.experiences=123"))
    assert (s.approx_name, s.seed, s.agent.alpha, s.agent.gamma) == ("table", 7, 0.25, 0.9)
    assert build(s).budget == 123
    m = validate(compose_run("approx.capacity=999"))
    assert m.approx.capacity == 999


@pytest.mark.parametrize("overrides, key", [
    (["agent.alpha=0"], "agent.alpha"),
    (["agent.alpha=1.5"], "agent.alpha"),
    (["agent.gamma=-0.1"], "agent.gamma"),
    (["agent.experiences=-1"], "agent.experiences"),
    (["approx.capacity=-3"], "approx.capacity"),
    (["approx.schedule=sideways"], "approx.schedule"),
    (["approx=batch", "approx.min_samples=0"], "approx.min_samples"),
    (["approx=lspi", "approx.basis=fourier"], "approx.basis"),
    (["env=seller", "protocol.sampling=random"], "protocol.sampling"),
    (["logger.every=-1"], "logger.every"),
    (["logger.compression=gzip"], "logger.compression"),
    (["agent.exploration.kind=boltzmann"], "agent.exploration.kind"),
    (["env.preset=huge"], "env.preset"),
    (["env=gym", "protocol.eval_episodes=0"], "protocol.eval_episodes"),
    (["env=gym", "env.bounds=[[1,0]]"], "env.bounds[0]"),
    (["env=worm", "protocol.reference_cycles=0"], "protocol.reference_cycles"),
])
def test_out_of_range_values_name_their_key(compose_run, overrides, key):
    with pytest.raises(ConfigError) as exc:
        validate(compose_run(*overrides))
    msg = str(exc.value)
    assert msg.startswith(f"{key}:"), msg
    assert "\n" not in msg


@pytest.mark.parametrize("overrides, key", [
    (["approx.capacity=4"], "approx.capacity"),  # the pendulum's 3-D domain needs 8 corners
    (["env=gym", "env.id=NoSuchEnv-v0"], "env.id"),
    # the pendulum basis needs a 2-D state (the seller gets a basis of its own by default)
    (["env=seller", "approx=lspi", "approx.basis=pendulum"], "approx.basis"),
])
def test_values_that_only_fail_when_built_name_their_key(compose_run, overrides, key):
    with pytest.raises(ConfigError) as exc:
        build(validate(compose_run(*overrides)))
    assert str(exc.value).startswith(f"{key}:"), str(exc.value)


def test_a_protocol_must_fit_its_env(compose_run):
    with pytest.raises(ConfigError, match="^protocol:"):
        validate(compose_run("env=seller", "protocol=worm"))


def test_pendulum_preset_and_overrides(compose_run):
    s = validate(compose_run("env.preset=small", "env.failure_angle=0.4"))
    p = s.env.physics()
    assert p.angle_range == (-0.6, 0.6) and p.failure_angle == 0.4


def test_each_problem_takes_its_own_tuning_file(compose_run):
    # conf/tuning/<env>_moving.yaml: one setting per problem (docs/decisions.md D52); the
    # worm and the grid world keep the learner's defaults
    seller = validate(compose_run("env=seller")).approx
    assert (seller.fallback, seller.make_room, seller.rupture_evidence,
            seller.merging_threshold) == ("counts", "global", 2, 0.01)
    for env in ("pendulum", "gym"):
        a = validate(compose_run(f"env={env}")).approx
        assert (a.rupture_evidence, a.merging_threshold, a.fallback) == (3, 0.01, "spread")
    defaults = asdict(MovingConfig())
    for env in ("worm", "gridworld"):
        a = validate(compose_run(f"env={env}")).approx
        assert {k: getattr(a, k) for k in defaults} == defaults
    # the command line still has the last word
    assert validate(compose_run("env=seller", "approx.fallback=spread")).approx.fallback \
        == "spread"


def test_a_tuning_file_is_named_only_where_it_exists():
    from mpq_cli.app import tuning_file

    assert tuning_file("seller_moving") == "tuning/seller_moving.yaml"
    assert tuning_file("seller_table") is None  # Hydra names the optional option anyway
    assert tuning_file(None) is None


# ------------------------------------------------------------------------- the budget (issue 26)
@pytest.mark.parametrize("env", ENVS)
def test_a_budget_of_no_experiences_is_refused_on_every_problem(compose_run, env):
    with pytest.raises(ConfigError, match=r"^agent.experiences: must be an integer >= 1"):
        build(validate(compose_run(f"env={env}", "agent.experiences=0")))


@pytest.mark.parametrize("env", ENVS)
def test_the_budget_has_one_key(compose_run, env):
    s = validate(compose_run(f"env={env}"))
    assert "experiences" not in OmegaConf.structured(type(s.protocol))  # not a protocol key
    assert build(validate(compose_run(f"env={env}", "agent.experiences=300"))).budget == 300
    with pytest.raises(ConfigError, match=r"^protocol.experiences: no longer a key; the "
                       r"budget is agent.experiences: give agent.experiences=300$"):
        validate(compose_run(f"env={env}", "+protocol.experiences=300"))


def test_a_batch_learner_keeps_a_given_budget(compose_run):
    b = build(validate(compose_run("env=seller", "approx=batch", "approx.batch_size=120",
                                   "agent.experiences=300")))
    assert b.budget == 300
    # no budget given: whole batches, batch_size x (1 + extra_iterations)
    b = build(validate(compose_run("env=seller", "approx=batch", "approx.batch_size=120",
                                   "approx.extra_iterations=2")))
    assert b.budget == 360


def test_extra_iterations_must_agree_with_a_given_budget(compose_run):
    with pytest.raises(ConfigError, match=r"^approx.extra_iterations: 2 makes the budget 360 "
                       r"experiences \(3 whole batches of 120\), which conflicts with "
                       r"agent.experiences=500"):
        build(validate(compose_run("env=seller", "approx=batch", "approx.batch_size=120",
                                   "approx.extra_iterations=2", "agent.experiences=500")))
    b = build(validate(compose_run("env=seller", "approx=batch", "approx.batch_size=120",
                                   "approx.extra_iterations=2", "agent.experiences=360")))
    assert b.budget == 360


def test_a_given_budget_wins_over_the_pendulums_thesis_count(compose_run, caplog):
    ov = ("env=pendulum", "approx=lspi", "env.preset=small")  # conf/tuning: the thesis's 648
    assert build(validate(compose_run(*ov))).budget == 648
    with caplog.at_level("INFO", logger="mpq_cli"):
        assert build(validate(compose_run(*ov, "agent.experiences=216"))).budget == 216
    assert "budget: 216 experiences (agent.experiences), not the 648" in caplog.text


# ---------------------------------------------------------- discounting a continuing task
@pytest.mark.parametrize("env", ["seller", "worm"])
def test_gamma_1_is_refused_where_no_episode_ends(compose_run, env):
    with pytest.raises(ConfigError, match=rf"^agent.gamma: must be < 1 for env={env}, a "
                       r"continuing task \(no terminal state"):
        build(validate(compose_run(f"env={env}", "agent.gamma=1")))


@pytest.mark.parametrize("env", ["pendulum", "gridworld", "gym"])
def test_gamma_1_is_allowed_where_episodes_can_end(compose_run, env):
    assert build(validate(compose_run(f"env={env}", "agent.gamma=1"))).budget >= 1


@pytest.mark.parametrize("override", [
    "+approx.capcity=100", "++approx.capcity=100", "+protocol.sampling_=uniform",
    "+logger.evry=3", "+agent.alpah=0.3", "++agent.exploration.epsilonn=0.2",
    "+env.price_stpe=2"])
def test_a_key_added_with_plus_is_checked_like_any_other(compose_run, override):
    # Hydra lets + and ++ add a key to a structured node; OmegaConf's merge would keep it,
    # so the typo would be recorded in config.yaml and never read
    key = override.lstrip("+").split("=")[0]
    with pytest.raises(ConfigError, match=rf"^{key.replace('.', r'[.]')}: unknown key; "
                                          r"allowed here: "):
        validate(compose_run("env=seller", override))


def test_a_free_form_mapping_still_takes_added_keys(compose_run):
    s = validate(compose_run("env=gym", "+env.kwargs.max_episode_steps=50"))
    assert s.env.kwargs == {"max_episode_steps": 50}
