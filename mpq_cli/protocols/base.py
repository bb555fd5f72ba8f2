"""What every protocol shares: where its events go, and what it returns."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, Self

import numpy as np

from mpq_cli.approx.base import Approximator, Block, Update

if TYPE_CHECKING:
    from mpq_cli.agent import Explorer

log = logging.getLogger(__name__)


class ProtocolConfig:
    """What the runner asks of a protocol's settings; every protocol's config dataclass
    derives from this (or from :class:`EvaluatesEvery`) and so declares it."""

    experiences: int
    """The most learning experiences the protocol feeds (a field of every subclass, whose
    default is the protocol's own budget). It is not a setting of ``mpq run``: the budget
    there is ``agent.experiences``, which the runner puts here (:attr:`runtime_fields`)."""
    runtime_fields: ClassVar[tuple[str, ...]] = ("experiences",)
    """Fields the runner fills in, which the Hydra schema (``protocol.*``) leaves out: one
    key per setting, so the budget is ``agent.experiences`` alone."""
    own_rounds: ClassVar[bool] = False
    """True where the protocol itself fits the learner (``finish``) after rounds of its own
    and stops by its own rule (the pendulum's rounds): a batch learner's batches then set
    neither its budget nor where it evaluates."""

    def unread(self) -> dict[str, str]:
        """The run's settings these protocol settings leave unread, as dotted keys
        (``agent.exploration``: every field under it), each with the one line saying what
        would read it. ``mpq run`` refuses a change to one of them from its preset; the
        default is none."""
        return {}

    def with_experiences(self, experiences: int) -> Self:
        """These settings with the budget ``experiences``."""
        return dataclasses.replace(self, experiences=experiences)  # type: ignore[type-var]

    def at_batch_ends(self, size: int) -> Self:
        """These settings for a learner that learns in batches of ``size``: every periodic
        evaluation on a batch end, since one mid-batch would fit the partial batch and so
        change what the learner does. The default has no periodic evaluation to move."""
        return self


class EvaluatesEvery(ProtocolConfig):
    """A protocol that evaluates the greedy policy every ``eval_every`` experiences (0: only
    at the end)."""

    eval_every: int

    def at_batch_ends(self, size: int) -> Self:
        every = self.eval_every
        rounded = -(-every // size) * size
        if every <= 0 or rounded == every:
            return self
        log.info("evaluating every %d experiences (whole batches) instead of %d", rounded,
                 every)
        return dataclasses.replace(self, eval_every=rounded)  # type: ignore[type-var]


class ProtocolRunner(Protocol):
    """A protocol: feed ``approx`` learning experiences from ``env`` as ``config`` says,
    choosing actions with ``explorer`` and drawing from ``rng``, tell ``recorder`` of each
    event, and return what the run found."""

    def __call__(self, approx: Approximator, env: Any, config: Any, rng: np.random.Generator,
                 explorer: Explorer, recorder: Recorder | None = None, /) -> Outcome: ...


class Recorder(Protocol):
    """Receives a protocol's events (the runner logs them to MCAP and shows progress)."""

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None: ...

    def block_end(self, start: int, stop: int) -> int:
        """Where a block of experiences ``start, start + 1, ...`` should end (exclusive, at
        most ``stop``): the next point at which the recorder must see the approximator
        between two experiences (a logged snapshot or counters, a progress update)."""
        ...

    def experience_block(self, start: int, episode: int | np.ndarray, s: np.ndarray,
                         a: np.ndarray, r: np.ndarray, s_next: np.ndarray,
                         terminal: np.ndarray, block: Block) -> None:
        """Experiences ``start, start + 1, ...`` (rows, as ``Approximator.learn_block`` takes
        them, and what it returned), recorded exactly as ``experience`` would record them
        one by one. ``episode`` is every row's episode, or an ``(n,)`` array of each row's.
        The block ends where ``block_end`` said it may."""
        ...

    def evaluating(self, index: int) -> None:
        """An evaluation after ``index`` experiences starts now (before ``approx.finish()``):
        the runner's moment to flush its log ahead of a possibly long fit and evaluation."""
        ...

    def evaluation(self, index: int, results: dict[str, Any]) -> None: ...


class BaseRecorder:
    """A recorder to subclass: it keeps nothing, and unrolls a block of experiences into
    one ``experience`` call per row, so a subclass that only overrides ``experience`` sees
    every experience however the protocol made them."""

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        pass

    def block_end(self, start: int, stop: int) -> int:
        return stop

    def experience_block(self, start: int, episode: int | np.ndarray, s: np.ndarray,
                         a: np.ndarray, r: np.ndarray, s_next: np.ndarray,
                         terminal: np.ndarray, block: Block) -> None:
        episodes = np.broadcast_to(np.asarray(episode, dtype=np.int64), (len(r),))
        for k in range(len(r)):
            self.experience(start + k, int(episodes[k]), s[k], a[k], float(r[k]), s_next[k],
                            bool(terminal[k]), Update(float(block.delta[k]),
                                                      bool(block.applied[k])))

    def evaluating(self, index: int) -> None:
        pass

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        pass


class NullRecorder(BaseRecorder):
    """A recorder that keeps nothing."""

    def experience_block(self, start: int, episode: int | np.ndarray, s: np.ndarray,
                         a: np.ndarray, r: np.ndarray, s_next: np.ndarray,
                         terminal: np.ndarray, block: Block) -> None:
        pass


@dataclass
class Outcome:
    """What a protocol run found: the figures ``summary.json`` needs."""

    experiences: int
    """Learning experiences used."""
    eval: dict[str, Any]
    """The final evaluation (seller: ``profit``; pendulum: ``balance_steps``,
    ``solved_after``; worm: ``speed``, ``speed_minus_x``, ``speed_circle``; gridworld:
    ``return``, ``steps``, ``reached_bridge``; gym: ``return``, ``returns``, ``steps``),
    JSON-serialisable."""
    history: list[dict[str, Any]] = field(default_factory=list)
    """Every evaluation on the way, each with the experiences used so far (``index``)."""
    trajectories: dict[str, list[list[float]]] = field(default_factory=dict)
    """Paths of the final greedy policy, ``[[x, y], ...]`` per task (worm: the centre of mass
    on the "x", "minus_x" and "circle" tasks); empty where a protocol records none."""


def evaluate_and_record(approx: Approximator, rec: Recorder, history: list[dict[str, Any]],
                        index: int, judge: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """One evaluation after ``index`` learning experiences, as every protocol makes it: tell
    the recorder, fit (``approx.finish()``), ``judge()`` the greedy policy, record the
    results and append them, with their ``index``, to ``history``. Returns the results."""
    rec.evaluating(index)
    approx.finish()
    results = judge()
    rec.evaluation(index, results)
    history.append({"index": index, **results})
    return results

