"""The bridge grid world (thesis 2.2, figures 2.1-2.3)."""

from __future__ import annotations

from gymnasium.utils.env_checker import check_env

from mpq_cli.envs.gridworld import BRIDGE, INTERIOR, START, E, GridWorldEnv, N, S, W, transition

BORDER = [c for c in range(1, 21) if c not in INTERIOR]


def test_check_env_passes():
    check_env(GridWorldEnv(), skip_render_check=True)


def test_layout():
    assert (START, BRIDGE) == (12, 10)
    assert INTERIOR == {7, 8, 9, 12, 13, 14}
    env = GridWorldEnv()
    assert env.observation_space.n == 20 and env.observation_space.start == 1
    assert env.action_space.n == 4 and (N, S, W, E) == (0, 1, 2, 3)


def test_thesis_episode():
    env = GridWorldEnv()
    obs, _ = env.reset(seed=0)
    assert obs == 12
    got = []
    for cell, action in [(12, E), (13, N), (8, W), (7, N)]:
        assert env.cell == cell
        obs, reward, terminated, truncated, _ = env.step(action)
        got.append((obs, reward, terminated, truncated))
    assert got == [(13, 0.0, False, False), (8, 0.0, False, False), (7, 0.0, False, False),
                   (2, -8.0, True, False)]


def test_east_from_9_reaches_the_bridge():
    assert transition(9, E) == (10, 8.0, True)


def test_interior_moves():
    # every move within the interior: 0 reward, not terminal, one cell in the right direction
    delta = {N: -5, S: 5, W: -1, E: 1}
    for cell in INTERIOR:
        for action, d in delta.items():
            nxt, reward, terminal = transition(cell, action)
            assert nxt == cell + d
            if nxt in INTERIOR:
                assert (reward, terminal) == (0.0, False)


def test_every_border_arrival_is_terminal_and_water_pays_minus_8():
    arrived = set()
    for cell in INTERIOR:
        for action in (N, S, W, E):
            nxt, reward, terminal = transition(cell, action)
            if nxt not in INTERIOR:
                arrived.add(nxt)
                assert terminal
                assert reward == (8.0 if nxt == BRIDGE else -8.0)
    # all border cells next to the interior are reached (corners are not adjacent to it)
    assert arrived == set(BORDER) - {1, 5, 16, 20}


def test_reset_always_to_start():
    env = GridWorldEnv()
    for seed in (None, 0, 1):
        env.reset(seed=seed)
        env.step(S)
        obs, _ = env.reset(seed=seed)
        assert obs == 12
