"""``Approximator.greedy_index``: the protocols' greedy step must act on exactly the action
``greedy`` returns, for every registered approximator, with one and with two action
dimensions (the flat index is C order), off the grid and outside the box."""

from __future__ import annotations

import numpy as np
import pytest

from mpq_cli import registry as R
from mpq_cli.approx.base import Approximator
from mpq_cli.domain import Dim, Domain

ONE_ACTION = Domain([Dim("x", 0, 10, 1), Dim("v", -1, 1, 0.5)], [Dim("a", -2, 2, 1)])
TWO_ACTIONS = Domain([Dim("x", 0, 10, 1)], [Dim("a", -1, 1, 1), Dim("b", 0, 3, 1)])
SETTINGS = {"lspi": {"basis": "polynomial", "degree": 2}}  # its default basis is the pendulum's


def index_of_greedy(ap: Approximator, state: list[float]) -> int:
    """The flat index of ``greedy(state)``'s coordinates, the slow way."""
    coords, _ = ap.greedy(state)
    k, _ = ap.domain.grid_index(np.asarray(coords, dtype=np.float64), ap.domain.n_state)
    return ap.domain.action_index(k)


def trained(name: str, domain: Domain, rng: np.random.Generator) -> Approximator:
    spec = R.approx_spec(name)
    ap = spec.make(domain, spec.config(**SETTINGS.get(name, {})), 0.5, 0.9)
    lows = np.array([d.low for d in domain.dims])
    highs = np.array([d.high for d in domain.dims])
    ns = domain.n_state
    for _ in range(300):
        p = rng.uniform(lows, highs)
        s2 = rng.uniform(lows[:ns], highs[:ns])
        ap.learn(p[:ns], p[ns:], float(rng.normal()), s2, bool(rng.random() < 0.1))
    ap.finish()
    return ap


@pytest.mark.parametrize("domain", [ONE_ACTION, TWO_ACTIONS], ids=["one", "two"])
@pytest.mark.parametrize("name", list(R.APPROXES))
def test_greedy_index_is_the_index_of_greedy(name, domain):
    rng = np.random.default_rng(7)
    ap = trained(name, domain, rng)
    ns = domain.n_state
    lows = np.array([d.low for d in domain.state])
    highs = np.array([d.high for d in domain.state])
    seen = set()
    for _ in range(200):
        # off the grid, and a fifth of them outside the box
        state = rng.uniform(lows - 0.25 * (highs - lows), highs + 0.25 * (highs - lows))
        for given in (state, state.tolist()):
            k = ap.greedy_index(given)
            assert isinstance(k, int)
            assert k == index_of_greedy(ap, list(state)), (name, state)
            assert Approximator.greedy_index(ap, given) == k  # the interface's default
            seen.add(k)
    assert ns >= 1 and len(seen) > 1  # the learners do prefer different actions somewhere


def counters(ap: Approximator) -> tuple:
    tree = getattr(ap, "tree", None)
    return (getattr(ap, "clipped", None), None if tree is None else tree.stats)


@pytest.mark.parametrize("name", list(R.APPROXES))
def test_greedy_index_counts_clipped_states_as_greedy_does(name):
    # the run's counters (the tree's clips in /approx/stats and summary.json) must not
    # depend on which of the two a protocol calls
    one, two = (trained(name, ONE_ACTION, np.random.default_rng(3)) for _ in range(2))
    assert counters(one) == counters(two)
    rng = np.random.default_rng(4)
    for _ in range(100):
        state = rng.uniform([-5, -2], [15, 2])  # about half outside the box
        one.greedy(state)
        two.greedy_index(state)
    assert counters(one) == counters(two)
