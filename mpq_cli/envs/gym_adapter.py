"""Any gymnasium environment with a Box observation and a Discrete action space, as a domain
for our approximators (``env=gym env.id=MountainCar-v0``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from mpq_cli.constraints import Constraint, FieldError, Interval, check, check_value
from mpq_cli.domain import Dim, Domain


@dataclass
class GymConfig:
    """Settings of the gymnasium adapter (``env=gym``)."""

    id: str = "MountainCar-v0"
    """The registered gymnasium id."""
    # OmegaConf rejects an int inside a typed nested list (``[[-3, 3]]`` as list[list[float]]),
    # so the field takes any list and __post_init__ checks the numbers
    bounds: list[Any] | None = None
    """``[low, high]`` per observation dimension; needed where the Box is unbounded, and
    overrides the Box's bounds where given (None entries keep the Box's)."""
    bins: int = 20
    """Grid steps per observation dimension: resolution = (high - low) / bins."""
    kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for ``gymnasium.make``."""

    constraints: ClassVar[dict[str, Constraint]] = {"bins": Interval(int, 1)}

    def __post_init__(self) -> None:
        check(self)
        for i, b in enumerate(self.bounds or []):
            if b is None:
                continue
            try:
                low, high = (float(x) for x in b)
            except (TypeError, ValueError):
                raise FieldError(f"bounds[{i}]", f"must be [low, high] numbers or null, "
                                                 f"got {b!r}") from None
            if not low < high:
                raise FieldError(f"bounds[{i}]", f"needs low < high, got {b!r}")


def gym_domain(env: gym.Env, bounds: Sequence[Sequence[float] | None] | None = None,
               bins: int = 20) -> Domain:
    """The domain of ``env``: one state dim per Box coordinate, one action dim of the indices."""
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        raise ValueError(f"the observation space must be a 1-D Box, got {obs}")
    if not isinstance(act, gym.spaces.Discrete) or act.n < 2:
        raise ValueError(f"the action space must be Discrete with >= 2 actions, got {act}")
    check_value("bins", bins, GymConfig.constraints["bins"])
    n = obs.shape[0]
    if bounds is not None and len(bounds) != n:
        raise FieldError("bounds", f"{n} observation dimensions, got {len(bounds)} bounds")
    dims = []
    for i in range(n):
        given = bounds[i] if bounds is not None else None
        low, high = (float(obs.low[i]), float(obs.high[i])) if given is None else map(float, given)
        if not (np.isfinite(low) and np.isfinite(high)):
            raise FieldError("bounds", f"observation dimension {i} is unbounded "
                             f"({low}, {high}); give [low, high] for it")
        dims.append(Dim(f"obs{i}", low, high, (high - low) / bins))
    start = int(act.start)
    return Domain(state=dims, action=[Dim("action", start, start + int(act.n) - 1, 1)])


def make_gym(cfg: GymConfig) -> tuple[gym.Env, Domain]:
    """The environment named by ``cfg.id`` and its domain."""
    try:
        env = gym.make(cfg.id, **dict(cfg.kwargs))
    except gym.error.Error as exc:
        raise FieldError("id", f"cannot make gymnasium environment {cfg.id!r}: {exc}") from None
    try:
        return env, gym_domain(env, cfg.bounds, cfg.bins)
    except FieldError:
        raise
    except ValueError as exc:  # a space this adapter cannot grid: the id chose it
        raise FieldError("id", f"{cfg.id}: {exc}") from None
