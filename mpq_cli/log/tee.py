"""One :class:`~mpq_cli.log.writer.RunLogWriter` that writes to several: ``run.mcap`` and the
live view (``logger.live=true``), in that order."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mpq_cli.log.writer import RunLogWriter

__all__ = ["TeeLog"]


class TeeLog:
    """Every call goes to each writer in turn; the counts are the first writer's. Closing
    closes them all, even when one fails (its error is raised after)."""

    def __init__(self, writers: Sequence[RunLogWriter]) -> None:
        if not writers:
            raise ValueError("TeeLog needs at least one writer")
        self.writers = list(writers)

    def experience(self, index: int, episode: int, s: Any, a: Any, r: float, s_next: Any,
                   terminal: bool, delta: float = 0.0, applied: bool = False) -> bool:
        logged = [w.experience(index, episode, s, a, r, s_next, terminal, delta, applied)
                  for w in self.writers]
        return logged[0]

    def experiences(self, start: int, episode: Any, s: Any, a: Any, r: Any, s_next: Any,
                    terminal: Any, delta: Any, applied: Any) -> int:
        counts = [w.experiences(start, episode, s, a, r, s_next, terminal, delta, applied)
                  for w in self.writers]
        return counts[0]

    def snapshot(self, index: int, snapshot: Mapping[str, Any]) -> None:
        for w in self.writers:
            w.snapshot(index, snapshot)

    def stats(self, index: int, counters: Mapping[str, Any]) -> None:
        for w in self.writers:
            w.stats(index, counters)

    def eval(self, index: int, results: Mapping[str, Any]) -> None:
        for w in self.writers:
            w.eval(index, results)

    def flush(self) -> None:
        for w in self.writers:
            w.flush()

    def close(self) -> None:
        error: BaseException | None = None
        for w in self.writers:
            try:
                w.close()
            except BaseException as exc:  # noqa: BLE001 - the others still close
                error = error or exc
        if error is not None:
            raise error
