"""mpq-chain installed as a plugin: its components are mpq's, its runs log what the closed
schemas allow, the report shows them, and the chain's values are the known optimum."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from mcap.reader import make_reader
from mpq_chain.chain import ChainConfig, ChainEnv, make_chain, optimal_q, policy_values
from mpq_chain.linear import LinearConfig, LinearQ

from mpq_cli import QTable, registry
from mpq_cli.log.schemas import SCHEMAS

SMALL = ("agent.experiences=300", "protocol.eval_every=150", "logger.progress=off")


def mpq(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mpq_cli", *args], cwd=cwd, text=True,
                          capture_output=True, timeout=600)


def test_the_entry_points_register_both_components():
    assert "chain" in registry.ENVS and "linear" in registry.APPROXES
    assert registry.ENVS["chain"].headline == "value_fraction"


def test_the_chain_passes_gymnasiums_checker():
    check_env(ChainEnv(), skip_render_check=True)


def test_the_optimum_is_what_the_chain_says():
    cfg = ChainConfig(n_states=20, success=0.9, rewarded=[0, 19], gamma=0.9)
    q = optimal_q(cfg, cfg.gamma)
    policy = q.argmax(axis=1)
    # walk towards the nearer rewarded end: left in the first half, right in the second
    assert list(policy[:10]) == [0] * 10 and list(policy[10:]) == [1] * 10
    # V* is the optimal policy's own value, and the values are symmetric
    assert np.allclose(policy_values(cfg, cfg.gamma, policy), q.max(axis=1))
    assert np.allclose(q.max(axis=1), q.max(axis=1)[::-1])
    # a policy that walks away from both ends is worth less everywhere
    assert np.all(policy_values(cfg, cfg.gamma, 1 - policy) < q.max(axis=1))


def test_one_hot_linear_q_is_the_table():
    env, domain = make_chain(ChainConfig())
    lin, table = LinearQ(domain, LinearConfig(), 0.3, 0.9), QTable(domain, None, 0.3, 0.9)
    rng = np.random.default_rng(1)
    s, _ = env.reset(seed=1)
    for _ in range(500):
        a = int(rng.integers(2))
        s2, r, *_ = env.step(a)
        assert lin.learn([s], [a], r, [s2], False).delta == pytest.approx(
            table.learn([s], [a], r, [s2], False).delta)
        s = s2
    for state in range(20):
        assert lin.greedy_index([state]) == table.greedy_index([state])


@pytest.mark.parametrize("approx", ["linear", "moving"])
def test_a_run_logs_what_the_schemas_allow(tmp_path, approx):
    done = mpq("run", "env=chain", f"approx={approx}", *SMALL, f"hydra.run.dir={tmp_path}/r",
               cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert 0 < summary["eval"]["value_fraction"] <= 1 + 1e-9
    topics = set()
    with open(tmp_path / "r" / "run.mcap", "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            topics.add(channel.topic)
            if channel.topic in SCHEMAS and not SCHEMAS[channel.topic][0].startswith("foxglove"):
                jsonschema.validate(json.loads(message.data), SCHEMAS[channel.topic][1])
    assert {"/experience", "/eval", "/approx/snapshot", "/approx/stats"} <= topics


def test_a_sweep_and_its_report_show_the_chain(tmp_path):
    done = mpq("run", "-m", "env=chain", "approx=linear,table", "seed=0,1,2", *SMALL,
               f"hydra.sweep.dir={tmp_path}/s", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "6 jobs: 6 completed" in done.stdout + done.stderr
    done = mpq("report", str(tmp_path / "s"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    table = (tmp_path / "s" / "report" / "tables" / "problems.md").read_text()
    assert "| chain" in table and "linear Q" in table and "explicit table" in table
    assert (tmp_path / "s" / "report" / "figures" / "learning_curves_chain.png").is_file()
