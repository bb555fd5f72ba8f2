"""The swimming worm (thesis 4.3): API, determinism, swimming physics and the task frames."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpq_cli.envs  # noqa: F401 - registers the environments
from mpq_cli.envs.worm import (
    N_ACTIONS,
    N_BINS,
    WormEnv,
    best_fixed_gaits,
    decode_action,
    encode_action,
    heading_bin,
)

# travelling waves from head to tail, with the full symmetric range on muscle 1
WAVES = [encode_action(1, p1, p2) for p1, p2 in [(1, 2), (1, 1), (2, 4), (2, 3), (1, 3)]]


def swim(env: WormEnv, action: int, cycles: int, heading: float) -> tuple[float, float, float]:
    """(dx, dy, total reward) of the centre of mass in the target frame over ``cycles``."""
    env.reset(options={"heading": heading})
    dx = dy = total = 0.0
    for _ in range(cycles):
        _, r, terminated, truncated, info = env.step(action)
        assert not terminated and not truncated
        dx, dy, total = dx + info["dx"], dy + info["dy"], total + r
    return dx, dy, total


def test_check_env_passes():
    check_env(WormEnv(), skip_render_check=True)
    # through the registry, so the checker also tries the other render modes
    check_env(gymnasium.make("mpq/Worm-v0", render_mode="rgb_array").unwrapped)


def test_action_code_round_trips():
    codes = [encode_action(*decode_action(a)) for a in range(N_ACTIONS)]
    assert codes == list(range(N_ACTIONS))
    assert decode_action(encode_action(2, 3, 4)) == (2, 3, 4)
    with pytest.raises(ValueError):
        decode_action(N_ACTIONS)


def test_same_seed_same_trajectory_other_seed_other_start():
    def run(seed: int) -> np.ndarray:
        env = WormEnv()
        env.reset(seed=seed)
        env.action_space.seed(seed)
        for _ in range(5):
            env.step(env.action_space.sample())
        return np.array(env.trajectory)

    a, b, c = run(3), run(3), run(4)
    assert a.shape == (6, 5, 2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0], c[0])  # the start heading comes from the seed


def test_reset_places_the_worm_straight_at_the_origin():
    env = WormEnv()
    obs, info = env.reset(options={"heading": 30.0})
    p = env.trajectory[0]
    assert np.allclose(p.mean(axis=0), 0.0, atol=1e-12)
    steps = np.diff(p, axis=0)
    assert np.allclose(steps, steps[0]) and np.isclose(np.hypot(*steps[0]), 1.0)
    assert info["heading_deg"] == pytest.approx(30.0)
    assert obs == 5  # (0, 36]


def test_some_gait_swims_forward():
    env = WormEnv()
    results = {a: swim(env, a, cycles=4, heading=0.0) for a in WAVES}
    best = max(results, key=lambda a: results[a][0])
    dx, dy, total = results[best]
    assert dx > 0.5  # an eighth of a body length (4) per cycle
    assert total / 4 > 0.1
    # steady swimming, not a one-off lurch from the start: twice the cycles, about twice
    # the distance
    dx8 = swim(env, best, cycles=8, heading=0.0)[0]
    assert 1.5 * dx < dx8 < 2.5 * dx


def test_mirrored_gait_mirrors_dy():
    plain, mirror = WormEnv(), WormEnv(mirror=True)
    action = encode_action(0, 2, 1)  # muscle 1 biased to one side: the worm veers
    dx, dy, _ = swim(plain, action, cycles=3, heading=0.0)
    mdx, mdy, _ = swim(mirror, action, cycles=3, heading=0.0)
    assert abs(dy) > 0.1
    assert mdx == pytest.approx(dx, abs=1e-6)
    assert mdy == pytest.approx(-dy, abs=1e-6)
    # the mirrored worm's shape is the reflection of the plain one in the x axis
    reflected = plain.trajectory[-1] * np.array([1.0, -1.0])
    np.testing.assert_allclose(mirror.trajectory[-1], reflected, atol=1e-6)


@pytest.mark.parametrize(
    ("offset", "heading", "expected"),
    [(0, -0.1, 4), (0, 0.1, 5), (0, 35.9, 5), (0, 36.1, 6), (0, -36.1, 3), (0, -35.9, 4),
     (0, 179.9, 9), (0, -179.9, 0), (0, 143.9, 8), (0, 144.1, 9), (0, 89, 7), (0, -89, 2),
     (180, 179.9, 4), (180, 0.1, 0), (180, 216.1, 6), (90, 90.1, 5), (90, 0, 2)],
)
def test_headings_map_to_bins(offset, heading, expected):
    env = WormEnv(offset=offset)
    obs, info = env.reset(options={"heading": heading})
    assert obs == expected
    assert heading_bin(info["relative_heading_deg"]) == expected


def test_bin_edges_are_the_thesis_table():
    # thesis 4.3.1: 0 -> (-180, -144], 1 -> (-144, -108], ..., 4 -> (-36, 0], 5 -> (0, 36],
    # ..., 9 -> (144, 180]
    for k in range(N_BINS):
        low, high = -180 + 36 * k, -144 + 36 * k
        assert heading_bin(high) == k
        assert heading_bin(low + 1e-9) == k
        assert heading_bin(high + 360) == k  # headings wrap
    assert heading_bin(-180) == 9  # -180 is 180


def test_bins_cover_the_circle_counter_clockwise():
    bins = [heading_bin(h) for h in np.arange(-179.5, 180.5, 1.0)]
    assert bins == sorted(bins) and set(bins) == set(range(N_BINS))
    assert all(bins.count(b) == 36 for b in range(N_BINS))


def test_minus_x_offset_rewards_moving_towards_minus_x():
    best = max(WAVES, key=lambda a: swim(WormEnv(), a, cycles=3, heading=0.0)[0])
    back, forth = WormEnv(offset=180), WormEnv(offset=0)
    # the same worm swimming towards -x (heading 180) under both targets
    dx_back, _, r_back = swim(back, best, cycles=3, heading=180.0)
    dx_forth, _, r_forth = swim(forth, best, cycles=3, heading=180.0)
    assert back.centre_of_mass()[0] < -0.3  # it did swim towards -x
    assert r_back > 0 > r_forth
    assert dx_back == pytest.approx(-dx_forth)


def test_offset_rate_turns_the_target():
    env = WormEnv(offset=10.0, offset_rate=2.5)
    env.reset(seed=0)
    offsets = [env.step(0)[4]["offset"] for _ in range(4)]
    assert offsets == pytest.approx([12.5, 15.0, 17.5, 20.0])


def test_render_draws_the_worm():
    env = WormEnv(render_mode="rgb_array", render_size=120, render_scale=12.0)
    env.reset(options={"heading": 0.0})
    env.step(WAVES[0])
    img = env.render()
    assert img.shape == (120, 120, 3) and img.dtype == np.uint8
    assert (img == (0, 0, 255)).all(axis=2).any()  # the head
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 3
    assert WormEnv().render() is None


def test_best_fixed_gaits_finds_the_best_forward_gait():
    # the centres of bin 5 ((0, 36]) and bin 0 ((-180, -144])
    ref = best_fixed_gaits({}, cycles=3, headings=[18.0, -162.0])
    assert set(ref) == {0, 5}
    action, speed = ref[5]
    assert 0 <= action < N_ACTIONS
    # no wave tried above does better than the exhaustive search's pick
    env = WormEnv()
    assert all(swim(env, a, 3, 18.0)[2] / 3 <= speed + 1e-12 for a in WAVES)
    assert swim(env, action, 3, 18.0)[2] / 3 == pytest.approx(speed)
    assert speed > 0.1


def test_the_best_fixed_gaits_are_searched_once_a_process_for_each_worm(monkeypatch):
    from mpq_cli.envs import worm as W

    calls = []
    search = W._search_fixed_gaits

    def counted(*args):
        calls.append(args)
        return search(*args)

    monkeypatch.setattr(W, "_search_fixed_gaits", counted)
    monkeypatch.setattr(W, "_BEST", {})
    first = W.best_fixed_gaits({}, cycles=2, headings=[18.0, -162.0])
    again = W.best_fixed_gaits({}, cycles=2, headings=[18.0, -162.0])
    assert again == first == search({}, 2, [18.0, -162.0]) and len(calls) == 1
    first[0] = (0, 0.0)  # the caller's copy: what is kept stays as it was found
    assert W.best_fixed_gaits({}, cycles=2, headings=[18.0, -162.0]) == again
    # another worm, other cycles or other headings: a search of its own
    other = W.best_fixed_gaits({"offset": 90.0}, cycles=2, headings=[18.0, -162.0])
    W.best_fixed_gaits({}, cycles=3, headings=[18.0, -162.0])
    W.best_fixed_gaits({}, cycles=2, headings=[18.0])
    assert len(calls) == 4 and other == search({"offset": 90.0}, 2, [18.0, -162.0])
