"""Environments of the thesis (seller, pendulum, worm, bridge grid world) and their models.

Importing this package registers them with gymnasium::

    import gymnasium, mpq_cli.envs
    env = gymnasium.make("mpq/Pendulum-v0", noise=0.0)
"""

from __future__ import annotations

import gymnasium

# id, entry point, steps before truncation (the thesis's evaluation lengths)
_ENVS = (
    ("mpq/Seller-v0", "mpq_cli.envs.seller:SellerEnv", 300),
    ("mpq/Pendulum-v0", "mpq_cli.envs.pendulum:PendulumEnv", 3000),
    ("mpq/Worm-v0", "mpq_cli.envs.worm:WormEnv", 100),
    ("mpq/GridWorld-v0", "mpq_cli.envs.gridworld:GridWorldEnv", 100),
)

for _id, _entry, _steps in _ENVS:
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry, max_episode_steps=_steps)


def warm_up_worm_kernels() -> None:
    """Compile the worm's kernels into numba's cache (``mpq_cli._warmup``); they import no
    pymunk, so this runs in pip's build environment too."""
    from mpq_cli.envs._worm_kernels import warm_up

    warm_up()
