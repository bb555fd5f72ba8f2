"""The report's progress bar: one step per run-reading, table, figure and oracle point."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from mpq_cli.config import PROGRESS_MODES, shows_progress

if TYPE_CHECKING:
    from tqdm import tqdm

__all__ = ["Progress", "check_mode"]


def check_mode(mode: str) -> None:
    """ValueError unless ``mode`` is one of ``logger.progress``'s modes."""
    if mode not in PROGRESS_MODES:
        raise ValueError(f"progress: {mode!r} is not one of {', '.join(PROGRESS_MODES)}")


class Progress:
    """The report's progress: a tqdm bar on stderr over the runs read, the tables built and
    the figures drawn, named by the step under way. ``mode`` is a run's ``logger.progress``
    policy (mpq_cli/runner.py): ``auto`` draws the bar only when stderr is a terminal,
    ``on`` always, ``off`` never; without a bar every method does nothing, so nothing is
    printed per step off a terminal."""

    def __init__(self, mode: str = "auto", total: int = 0) -> None:
        check_mode(mode)
        self._bar: tqdm[Any] | None = None
        self._open = False  # a step begun and not yet counted
        if shows_progress(mode):
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc="mpq report", unit="step", dynamic_ncols=True,
                             leave=True)

    def step(self, what: str) -> None:
        """``what`` begins (the step before it is done): the bar names it while it runs, so
        a long step (the capacity figure's oracle) shows what it waits for."""
        if self._bar is None:
            return
        if self._open:
            self._bar.update(1)
        self._open = True
        self._bar.set_postfix_str(what)

    def done(self, steps: int, what: str) -> None:
        """``steps`` steps done, as ``what`` says (the runs, read before the bar starts)."""
        if self._bar is None:
            return
        self._bar.set_postfix_str(what, refresh=False)
        self._bar.update(steps)
        self._bar.refresh()  # update draws at most every 0.1 s: this one shows

    def close(self) -> None:
        if self._bar is None:
            return
        if self._open:
            self._bar.update(1)
            self._open = False
        if self._bar.n >= self._bar.total:  # a report that stopped early keeps its last step
            self._bar.set_postfix_str("done", refresh=False)
        self._bar.close()
        self._bar = None
