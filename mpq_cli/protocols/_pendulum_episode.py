"""The pendulum's greedy evaluation episode as one compiled loop (docs/decisions.md D51).

An evaluation step in Python (the tree's greedy search, the integrator, the noise draw and
the observation) costs about 5.7 us; most pendulum runs spend half their time there, in
about 127,000 greedy steps. ``tree_episode`` runs a whole episode of a Moving Prototypes
policy in machine code: the same snapping, the same search (``max_over_actions``) and the
same integrator, in the same order, so the steps, states and clip counts are those of the
step-by-step loop (tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx.search import max_over_actions, snap
from mpq_cli.envs.pendulum import rk4_kernel

announce_compiles()

__all__ = ["tree_episode"]


@njit(cache=True)
def tree_episode(search, dlow, dres, box, rk4, forces, noise, noisy, failure, th, om, cap):
    """Greedy steps from ``(th, om)`` until ``|th| > failure`` or ``cap`` steps.

    ``search`` is ``max_over_actions``' arguments (the tree's arrays and its index buffer:
    ``GreedySearch.max_args``), ``dlow`` and ``dres`` the grid's lows and resolutions,
    ``box`` the observation Box ``(angle low, high, velocity low, high)`` and ``rk4`` the
    integrator's arguments after the state and the force. Step ``n`` pushes
    ``forces[action]``, plus ``noise[n]`` when ``noisy``. Returns the steps taken, how many
    observed states had to be clipped to the grid, the final state and False if a state was
    NaN (the caller then replays the episode step by step, which says so)."""
    ni, nb, pv, state, settings, dtop, x = search
    ns = 2
    obs = np.empty(ns)
    n = 0
    clips = 0
    h, substeps, g, ml, a, l43 = rk4
    while n < cap:
        if math.isnan(th) or math.isnan(om):  # the Box clips infinities, not NaN
            return n, clips, th, om, False
        # the observation (clipped to the Box), snapped to the grid as the tree snaps it
        obs[0] = min(max(th, box[0]), box[1])
        obs[1] = min(max(om, box[2]), box[3])
        if snap(obs, dlow, dres, dtop, x):
            clips += 1
        for i in range(ns, x.shape[0]):
            x[i] = 0
        max_over_actions(ni, nb, pv, state, settings, dtop, x)
        force = forces[x[ns]]
        if noisy:
            force += noise[n]
        th, om = rk4_kernel(th, om, force, h, substeps, g, ml, a, l43)
        n += 1
        if abs(th) > failure:
            break
    return n, clips, th, om, True
