"""The interface every Q-function approximator shares (README "The approximator" and "Baselines").

Moving Prototypes learns on-line from each experience; the batch-tree and LSPI learners
store experiences in ``learn`` and fit in ``finish``. The runner only talks to this
interface, so the same protocol drives all of them.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np

from mpq_cli.constraints import FieldError
from mpq_cli.domain import Domain, Point, check_experiences

if TYPE_CHECKING:  # the annotation only: the numpy-only learners need not import numba
    from mpq_cli.approx._tree import GreedySearch


def available_memory() -> int | None:
    """Bytes of memory available now (``MemAvailable``, else physical memory), or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def gigabytes(n: float) -> str:
    """``n`` bytes as ``"1.23 GB"`` (GiB)."""
    return f"{n / 2**30:.2f} GB"


def check_memory(key: str | None, what: str, need: int, fix: str,
                 group: str | None = None) -> None:
    """``"<what> needs about <need>, more than the <free> available; <fix>"`` when ``need``
    bytes exceed the memory available now, so a model too big for the machine is refused
    before it is allocated: a FieldError blaming ``key`` (of ``group``, see FieldError), or a
    plain ValueError where no one setting is to blame (the grid of several)."""
    have = available_memory()
    if have is not None and need > have:
        problem = (f"{what} needs about {gigabytes(need)}, more than the {gigabytes(have)} "
                   f"available; {fix}")
        raise FieldError(key, problem, group) if key is not None else ValueError(problem)


class Update(NamedTuple):
    """What one learning experience did."""

    delta: float
    """The TD step ``alpha (r + gamma max Q(s', .) - Q(s, a))`` (0 for learners that only store)."""
    applied: bool
    """Whether the model changed (False below the breaking threshold, or when only stored)."""


class Block(NamedTuple):
    """What ``learn_block`` did, one entry per row: each row's :class:`Update` and the
    ``tuples`` held right after it (so a run's high-water mark is the same either way)."""

    delta: np.ndarray
    """Each row's ``Update.delta``, ``(n,)`` floats."""
    applied: np.ndarray
    """Each row's ``Update.applied``, ``(n,)`` bools."""
    tuples: np.ndarray
    """``tuples`` after each row, ``(n,)`` ints."""


class Approximator(ABC):
    """A Q-function over ``domain`` that learns from ``(s, a, r, s', terminal)`` experiences.

    States and actions are coordinates in the domain's units: ``learn``, ``value`` and
    ``greedy`` take an action as its coordinates on the action grid (the price 99; a
    gymnasium action 2), and ``greedy`` gives it back so. ``greedy_index`` gives the same
    action as its flat index on the action grid (``Domain.action_index`` /
    ``Domain.action_point`` convert), for a protocol that indexes actions from 0."""

    domain: Domain
    held: ClassVar[str] = "tuples"
    """What ``tuples`` counts besides the experience in hand ("prototypes", "cells", ...)."""
    in_hand: ClassVar[int] = 0
    """The experience being learned, as ``tuples`` counts it: 1 for a learner that holds one
    at a time (the thesis's count, 4.1.4: the table's 10,201 cells are 10,202 tuples), 0 for
    one whose ``held`` are the experiences it stores."""

    def held_count(self, tuples: int) -> int:
        """The ``held`` things in ``tuples`` tuples (a prototype budget N caps these)."""
        return tuples - self.in_hand

    def tuples_text(self, tuples: int) -> str:
        """``tuples`` as its parts, so a budget reads as kept: "400 prototypes (+1 experience
        in hand = 401 tuples)", or "11,568 tuples (stored experiences and tree leaves)"."""
        if not self.in_hand:
            return f"{tuples:,} tuples ({self.held})"
        return (f"{self.held_count(tuples):,} {self.held} (+{self.in_hand} experience in hand "
                f"= {tuples:,} tuples)")

    @abstractmethod
    def value(self, state: Point, action: Point) -> float:
        """Q(state, action)."""

    @abstractmethod
    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        """``(action, value)`` maximising Q(state, .) over the action grid (ties: lowest index)."""

    def greedy_index(self, state: Point) -> int:
        """The flat index (``Domain.action_index``) of ``greedy(state)``'s action: what the
        protocols act on. Learners with a leaner path than ``greedy`` override it."""
        coords, _ = self.greedy(state)
        dom = self.domain
        idx, _ = dom.cell(coords, dom.n_state)  # snapped in plain numbers
        flat = 0
        for dim, k in zip(dom.action, idx, strict=True):  # C order, as Domain.action_index
            flat = flat * dim.n + k
        return flat

    def greedy_search(self) -> GreedySearch | None:
        """The compiled greedy search that is this learner's greedy policy (its tree's arrays
        and index buffer), for a protocol that runs whole greedy episodes in compiled code;
        None: the protocol calls ``greedy_index``."""
        return None

    @abstractmethod
    def learn(
        self,
        state: Point,
        action: Point,
        reward: float,
        next_state: Point,
        terminal: bool,
    ) -> Update:
        """Take one learning experience."""

    def learn_block(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                    next_states: np.ndarray, terminals: np.ndarray) -> Block:
        """``learn`` over rows, in order: exactly what one ``learn`` call per row would do.

        A protocol whose experiences do not depend on the learner (the seller's sweeps,
        grids and uniform draws) hands them over in blocks, and learners override this
        with one vectorised or compiled call. The rows are ``(n, state dims)``,
        ``(n, action dims)``, ``(n,)``, ``(n, state dims)`` and ``(n,)``."""
        n = len(rewards)
        check_experiences(np.asarray(states, dtype=np.float64).reshape(n, -1), actions, rewards,
                          next_states, terminals)  # a bad row refused before any is learnt
        delta, applied = np.zeros(n), np.zeros(n, dtype=np.bool_)
        tuples = np.zeros(n, dtype=np.int64)
        for k in range(n):
            update = self.learn(states[k], actions[k], float(rewards[k]), next_states[k],
                                bool(terminals[k]))
            delta[k], applied[k], tuples[k] = update.delta, update.applied, self.tuples
        return Block(delta, applied, tuples)

    def finish(self) -> None:  # noqa: B027 - on-line learners have nothing to finish
        """End of a batch: batch learners fit here; on-line learners do nothing."""

    @property
    def batch_size(self) -> int | None:
        """Experiences per batch of a learner that learns in batches: it fits each time this
        many are stored, so a batch ends at every multiple, and an evaluation anywhere else
        would fit a partial one. None: it learns from each experience as it comes."""
        return None

    @property
    def tuples_peak(self) -> int:
        """The most ``tuples`` held at any moment so far, seen from inside (a batch learner
        holds a whole batch for an instant before it fits): the runner's high-water mark
        counts it besides what it sees between experiences."""
        return self.tuples

    def stats(self) -> dict[str, int | float]:
        """The counters the run logs on /approx/stats: ``tuples``, and a tree's own counts
        where the learner has one (its prototypes, leaves, ruptures, merges, ...)."""
        return {"tuples": int(self.tuples)}

    @property
    @abstractmethod
    def tuples(self) -> int:
        """State-action-value tuples held now (thesis 4.1.4), the memory metric."""

    @abstractmethod
    def snapshot(self) -> dict[str, Any]:
        """A JSON-serialisable picture of the model, for the MCAP log."""
