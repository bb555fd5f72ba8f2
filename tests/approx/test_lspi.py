"""LSPI (Lagoudakis and Parr 2003): LSTDQ against closed-form Q^pi, policy iteration against
value iteration, terminal handling, the bases and the approximator interface."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.lspi import (
    LSPI,
    LSPIApproximator,
    LSPIConfig,
    pendulum_basis,
    polynomial_basis,
    rbf_grid_basis,
    tabular_basis,
)
from mpq_cli.domain import Dim, Domain

# Lagoudakis and Parr's chain walk (JMLR 2003, section 9.1): 4 states, L (0) / R (1) move
# as intended with probability 0.9 and the other way with 0.1 (clipped at the ends);
# reward 1 for reaching the two middle states.
N_S, N_A = 4, 2
REACH_REWARD = np.array([0.0, 1.0, 1.0, 0.0])
SUCCESS, FAIL = 9, 1  # multiplicities: 9 intended moves and 1 slip per (s, a)


def chain_model() -> tuple[np.ndarray, np.ndarray]:
    """P[s, a, s'] and expected reward R[s, a]."""
    P = np.zeros((N_S, N_A, N_S))
    for s in range(N_S):
        for a, step in ((0, -1), (1, 1)):
            P[s, a, min(max(s + step, 0), N_S - 1)] += SUCCESS / (SUCCESS + FAIL)
            P[s, a, min(max(s - step, 0), N_S - 1)] += FAIL / (SUCCESS + FAIL)
    return P, P @ REACH_REWARD


def chain_samples():
    """Every (s, a) exactly SUCCESS times to its intended and FAIL times to its slip state."""
    s, a, r, s2 = [], [], [], []
    for st in range(N_S):
        for ac, step in ((0, -1), (1, 1)):
            for nxt, count in ((st + step, SUCCESS), (st - step, FAIL)):
                nxt = min(max(nxt, 0), N_S - 1)
                s += [st] * count
                a += [ac] * count
                r += [REACH_REWARD[nxt]] * count
                s2 += [nxt] * count
    n = len(s)
    return (np.array(s, float).reshape(-1, 1), np.array(a), np.array(r),
            np.array(s2, float).reshape(-1, 1), np.zeros(n, dtype=bool))


def closed_form_q(policy: np.ndarray, gamma: float) -> np.ndarray:
    """Solve (I - gamma P_pi) q = r over (s, a) pairs, flattened action by action."""
    P, R = chain_model()
    # P_pi[(s, a), (s', pi(s'))] = P[s, a, s']
    P_pi = np.zeros((N_S, N_A, N_A, N_S))
    for s2 in range(N_S):
        P_pi[:, :, policy[s2], s2] = P[:, :, s2]
    P_pi = P_pi.reshape(N_S * N_A, N_A * N_S)  # rows (s, a); columns (a', s')
    rows = R.reshape(-1)
    # reorder rows to (a, s) to match the weight layout (action blocks of state features)
    perm = np.array([s * N_A + a for a in range(N_A) for s in range(N_S)])
    M = np.eye(N_S * N_A) - gamma * P_pi[perm]
    return np.linalg.solve(M, rows[perm])


def value_iteration(gamma: float, sweeps: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    P, R = chain_model()
    q = np.zeros((N_S, N_A))
    for _ in range(sweeps):
        q = R + gamma * P @ q.max(axis=1)
    return q, np.argmax(q, axis=1)


@pytest.mark.parametrize("policy", [[0, 0, 0, 0], [1, 1, 0, 0], [1, 0, 1, 0], [0, 1, 1, 1]])
def test_lstdq_tabular_equals_closed_form_q(policy):
    gamma = 0.9
    pol = np.array(policy)
    lspi = LSPI(tabular_basis(N_S), N_A, gamma=gamma)
    s, a, r, s2, t = chain_samples()
    w = lspi.lstdq(s, a, r, s2, t, next_actions=pol[s2[:, 0].astype(int)])
    np.testing.assert_allclose(w, closed_form_q(pol, gamma), rtol=0, atol=1e-8)


def test_lstdq_greedy_policy_of_given_weights():
    gamma = 0.8
    rng = np.random.default_rng(3)
    weights = rng.normal(size=N_S * N_A)
    pol = np.argmax(weights.reshape(N_A, N_S).T, axis=1)
    lspi = LSPI(tabular_basis(N_S), N_A, gamma=gamma)
    w = lspi.lstdq(*chain_samples(), weights=weights)
    np.testing.assert_allclose(w, closed_form_q(pol, gamma), rtol=0, atol=1e-8)


def test_lspi_reaches_the_optimal_policy_of_the_chain():
    gamma = 0.9
    q_star, pi_star = value_iteration(gamma)
    assert pi_star.tolist() == [1, 1, 0, 0]  # the paper's RRLL (guards the model above)
    lspi = LSPI(tabular_basis(N_S), N_A, gamma=gamma, epsilon=1e-6, max_iterations=20)
    w = lspi.fit(*chain_samples())
    assert lspi.converged
    assert 2 <= lspi.iterations <= 20  # starts from "always L", so at least one change
    assert w is lspi.weights
    greedy = [lspi.greedy([s]) for s in range(N_S)]
    assert greedy == pi_star.tolist()
    np.testing.assert_allclose(w.reshape(N_A, N_S).T, q_star, atol=1e-8)


def test_lspi_stops_at_max_iterations_without_converging():
    lspi = LSPI(tabular_basis(N_S), N_A, gamma=0.9, epsilon=1e-12, max_iterations=1)
    lspi.fit(*chain_samples())
    assert lspi.iterations == 1
    assert not lspi.converged


def test_terminal_next_state_contributes_no_future_value():
    gamma = 0.9
    # s=0 -> s'=1 terminal, r=1 ; s=1 -> s'=0 not terminal, r=5
    s = np.array([[0.0], [1.0]])
    s2 = np.array([[1.0], [0.0]])
    lspi = LSPI(tabular_basis(2), 1, gamma=gamma, epsilon=1e-9)
    w = lspi.fit(s, np.array([0, 0]), np.array([1.0, 5.0]), s2, np.array([True, False]))
    np.testing.assert_allclose(w, [1.0, 5.0 + gamma * 1.0], atol=1e-12)
    # the same samples without the terminal flag: Q(0) = 1 + gamma Q(1), Q(1) = 5 + gamma Q(0)
    w2 = lspi.fit(s, np.array([0, 0]), np.array([1.0, 5.0]), s2, np.array([False, False]))
    q0 = (1 + gamma * 5) / (1 - gamma ** 2)
    np.testing.assert_allclose(w2, [q0, 5 + gamma * q0], atol=1e-9)


def test_pendulum_basis_by_hand():
    b = pendulum_basis()
    assert b.k == 10
    q = math.pi / 4
    states = np.array([[0.0, 0.0], [q, -1.0], [3.0, -7.0]])
    phi = b.features(states)
    assert phi.shape == (3, 10)
    np.testing.assert_array_equal(phi[:, 0], 1.0)
    centres = [(x, y) for x in (-q, 0.0, q) for y in (-1.0, 0.0, 1.0)]
    for row, st in zip(phi, states, strict=True):
        expected = [math.exp(-((st[0] - cx) ** 2 + (st[1] - cy) ** 2) / 2) for cx, cy in centres]
        np.testing.assert_allclose(row[1:], expected, rtol=1e-12)
    # at the centre (0, 0) its RBF is exactly 1 and a unit-velocity neighbour is exp(-1/2)
    assert phi[0, 1 + 4] == 1.0
    assert phi[0, 1 + 3] == pytest.approx(math.exp(-0.5))
    assert phi[1, 1 + 6] == 1.0  # (pi/4, -1) is centre index 6


def test_rbf_grid_polynomial_and_tabular_bases():
    b = rbf_grid_basis([[0.0, 1.0], [5.0]], sigma=2.0)
    assert b.k == 3
    np.testing.assert_allclose(b.features(np.array([[1.0, 5.0]]))[0],
                               [1.0, math.exp(-1 / 8), 1.0])
    p = polynomial_basis(3, 2)
    assert p.k == 7
    np.testing.assert_allclose(p.features(np.array([[2.0, -1.0]]))[0],
                               [1, 2, 4, 8, -1, 1, -1])
    t = tabular_basis(3)
    np.testing.assert_array_equal(t.features(np.array([2, 0])), [[0, 0, 1], [1, 0, 0]])
    with pytest.raises(ValueError, match="tabular"):
        t.features(np.array([3]))


def test_greedy_ties_go_to_the_lowest_index():
    lspi = LSPI(pendulum_basis(), n_actions=3, gamma=0.95, epsilon=1e-2, max_iterations=20)
    assert lspi.weights.shape == (30,)
    assert lspi.greedy([0.3, -0.2]) == 0
    w = np.zeros(30)
    w[10] = w[20] = 1.0  # actions 1 and 2 tie on the constant feature
    lspi.weights = w
    assert lspi.greedy([0.3, -0.2]) == 1


def test_weights_are_laid_out_action_by_action():
    # action 1 always gives reward 2 and is terminal; action 0 gives 0: block 1's constant = 2
    lspi = LSPI(polynomial_basis(1, 1), n_actions=2, gamma=0.5, epsilon=1e-9)
    s = np.array([[0.0], [1.0], [2.0], [0.0], [1.0], [2.0]])
    a = np.array([0, 0, 0, 1, 1, 1])
    r = np.where(a == 1, 2.0, 0.0)
    w = lspi.fit(s, a, r, s, np.ones(6, dtype=bool))
    np.testing.assert_allclose(w, [0.0, 0.0, 2.0, 0.0], atol=1e-12)
    assert lspi.greedy([1.0]) == 1
    assert lspi.value([1.0], 1) == pytest.approx(2.0)


def chain_domain() -> Domain:
    return Domain([Dim("s", 0, 3, 1)], [Dim("move", -1, 1, 2)])  # actions -1 (L), +1 (R)


def test_approximator_stores_fits_and_reports():
    dom = chain_domain()
    cfg = LSPIConfig(basis="rbf", rbf_centres=[[0.0, 1.0, 2.0, 3.0]], rbf_sigma=0.3,
                     epsilon=1e-6)
    ap = LSPIApproximator(dom, cfg, gamma=0.9)
    assert isinstance(ap, Approximator)
    k = 5
    assert ap.tuples == 2 * k
    s, a, r, s2, t = chain_samples()
    for row in range(len(r)):
        up = ap.learn(s[row], [2.0 * a[row] - 1.0], r[row], s2[row], bool(t[row]))
        assert up == Update(0.0, False)
    assert ap.n_samples == len(r)
    assert ap.tuples == 2 * k + len(r)
    np.testing.assert_array_equal(ap.lspi.weights, 0.0)  # nothing fitted before finish
    ap.finish()
    assert ap.lspi.iterations >= 1
    assert np.any(ap.lspi.weights != 0)
    _, pi_star = value_iteration(0.9)
    for st in range(N_S):
        action, v = ap.greedy([float(st)])
        assert action == ((2.0 * pi_star[st] - 1.0),)
        assert v == pytest.approx(max(ap.value([float(st)], [-1.0]),
                                      ap.value([float(st)], [1.0])), abs=1e-12)
        assert v == pytest.approx(ap.value([float(st)], action), abs=1e-12)
    snap = ap.snapshot()
    back = json.loads(json.dumps(snap))
    assert back["approx"] == "lspi"
    assert back["n_samples"] == len(r)
    assert back["tuples"] == ap.tuples
    assert len(back["weights"]) == 2 * k
    assert back["basis"]["k"] == k
    assert back["iterations"] == ap.lspi.iterations
    assert back["converged"] == ap.lspi.converged


def test_approximator_sample_limit_and_default_bases():
    dom = Domain([Dim("angle", -1.5, 1.5, 0.5), Dim("vel", -5, 5, 1)],
                 [Dim("u", -50, 50, 50)])
    ap = LSPIApproximator(dom, LSPIConfig(max_samples=3), gamma=0.95)
    assert ap.basis.k == 10 and ap.lspi.n_actions == 3
    for i in range(5):
        ap.learn([0.0, 0.0], [50.0 * (i % 3) - 50.0], 1.0, [0.0, 0.1], False)
    assert ap.n_samples == 3 and ap.tuples == 30 + 3
    assert ap.action_index([50.0]) == 2 and ap.action_index([-50.0]) == 0
    assert LSPIApproximator(dom, LSPIConfig(basis="polynomial", degree=2)).basis.k == 5
    assert LSPIApproximator(dom, LSPIConfig(basis="rbf", rbf_per_dim=2)).basis.k == 5
    with pytest.raises(ValueError, match="pendulum"):
        LSPIApproximator(chain_domain(), LSPIConfig(basis="pendulum"))


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: LSPIConfig(basis="fourier"), "basis"),
        (lambda: LSPIConfig(epsilon=0.0), "epsilon"),
        (lambda: LSPIConfig(epsilon=-1.0), "epsilon"),
        (lambda: LSPIConfig(max_iterations=0), "max_iterations"),
        (lambda: LSPIApproximator(chain_domain(), LSPIConfig(basis="rbf"), gamma=1.5), "gamma"),
        (lambda: LSPIApproximator(chain_domain(), LSPIConfig(basis="rbf"), gamma=-0.1),
         "gamma"),
        (lambda: LSPI(pendulum_basis(), 3, gamma=2.0), "gamma"),
        (lambda: LSPI(pendulum_basis(), 3, epsilon=0.0), "epsilon"),
        (lambda: LSPI(pendulum_basis(), 3, max_iterations=0), "max_iterations"),
    ],
)
def test_bad_config_raises_naming_the_parameter(make, name):
    with pytest.raises(ValueError, match=name):
        make()


def test_bad_actions_are_rejected():
    lspi = LSPI(tabular_basis(2), 2)
    with pytest.raises(ValueError, match="actions"):
        lspi.fit(np.array([[0.0]]), np.array([2]), np.array([0.0]), np.array([[1.0]]),
                 np.array([False]))


def test_tabular_basis_on_a_grid_state_is_one_hot_on_the_grid_index() -> None:
    from mpq_cli.approx.lspi import LSPIApproximator, LSPIConfig
    from mpq_cli.domain import Dim, Domain

    dom = Domain([Dim("cell", 1, 20, 1)], [Dim("a", 0, 3, 1)])
    approx = LSPIApproximator(dom, LSPIConfig(basis="tabular"), gamma=0.5)
    phi = approx.basis.features(np.array([[1.0], [7.0], [20.0]]))
    assert phi.shape == (3, 20)
    assert np.argmax(phi, axis=1).tolist() == [0, 6, 19]
    assert phi.sum() == 3.0
    two_d = Domain([Dim("x", 0, 1, 1), Dim("y", 0, 1, 1)], [Dim("a", 0, 1, 1)])
    with pytest.raises(ValueError, match="tabular"):
        LSPIApproximator(two_d, LSPIConfig(basis="tabular"))


def test_stored_samples_grow_and_ring_like_the_deque_they_replace() -> None:
    from mpq_cli.approx.lspi import LSPIApproximator, LSPIConfig
    from mpq_cli.domain import Dim, Domain

    dom = Domain([Dim("cell", 0, 3, 1)], [Dim("a", 0, 1, 1)])
    rng = np.random.default_rng(0)
    rows = [(float(rng.integers(4)), int(rng.integers(2)), float(rng.normal()),
             float(rng.integers(4)), bool(rng.integers(2))) for _ in range(3000)]
    full = LSPIApproximator(dom, LSPIConfig(basis="tabular"), gamma=0.5)
    ring = LSPIApproximator(dom, LSPIConfig(basis="tabular", max_samples=700), gamma=0.5)
    last = LSPIApproximator(dom, LSPIConfig(basis="tabular"), gamma=0.5)
    for i, (s, a, r, s2, t) in enumerate(rows):
        full.learn([s], [a], r, [s2], t)
        ring.learn([s], [a], r, [s2], t)
        if i >= 3000 - 700:
            last.learn([s], [a], r, [s2], t)
    assert (full.n_samples, ring.n_samples, full.tuples) == (3000, 700, 8 + 3000)
    for approx in (full, ring, last):
        approx.finish()
    # the ring keeps exactly the newest 700 samples (order does not matter to LSTDQ)
    np.testing.assert_allclose(ring.lspi.weights, last.lspi.weights, atol=1e-9)
    s, a, r, s2, t = map(np.array, zip(*rows, strict=True))
    ref = LSPI(tabular_basis(4), 2, gamma=0.5)
    np.testing.assert_allclose(full.lspi.weights,
                               ref.fit(s.reshape(-1, 1), a, r, s2.reshape(-1, 1), t), atol=1e-9)


@pytest.mark.parametrize("max_samples", [0, 7])  # growing arrays, and a ring that wraps
def test_learn_block_stores_what_learn_stores(max_samples):
    dom = Domain([Dim("x", 0, 4, 1), Dim("v", -1, 1, 0.5)], [Dim("u", -50, 50, 50)])
    cfg = LSPIConfig(basis="polynomial", degree=2, max_samples=max_samples)
    one, blocks = (LSPIApproximator(dom, cfg, gamma=0.9) for _ in range(2))
    rng = np.random.default_rng(2)
    n = 1500  # past the first growth at 1,024 rows
    s, s2 = rng.uniform([-1, -2], [5, 2], (n, 2)), rng.uniform([-1, -2], [5, 2], (n, 2))
    a = rng.choice([-80.0, -50.0, -10.0, 0.0, 30.0, 50.0, 75.0], (n, 1))  # some clipped
    r, t = rng.normal(size=n), rng.random(n) < 0.2
    tuples = []
    for k in range(n):
        one.learn(s[k], a[k], float(r[k]), s2[k], bool(t[k]))
        tuples.append(one.tuples)
    got = np.concatenate([blocks.learn_block(s[i:j], a[i:j], r[i:j], s2[i:j], t[i:j]).tuples
                          for i, j in ((0, 5), (5, 1100), (1100, 1101), (1101, n))])
    assert got.tolist() == tuples
    assert (one.n_samples, one.clipped, one._next) == (blocks.n_samples, blocks.clipped,
                                                       blocks._next)
    for name in ("_s", "_a", "_r", "_s2", "_t"):
        m = one.n_samples
        assert np.array_equal(getattr(one, name)[:m], getattr(blocks, name)[:m]), name
