"""Means with bootstrap confidence intervals over seeds, and how the report prints them.

The interval is scipy's *percentile* bootstrap of the mean (``scipy.stats.bootstrap``,
``method="percentile"``, 9,999 resamples) with a fixed generator seed, so the same runs
always give the same report. Percentile rather than BCa: with the few seeds a sweep has
(2-10), BCa's jackknife acceleration is noisy and undefined when the values are all equal,
while the percentile interval always lies within the values' range and contains the mean.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

__all__ = ["N_RESAMPLES", "SEED", "fmt_ci", "fmt_num", "mean_ci", "mean_ci_columns"]

N_RESAMPLES = 9_999
SEED = 0
"""The bootstrap generator's seed: a report is deterministic."""

_RNG_KWARG: str | None = None


def _rng_kwarg() -> str:
    """``rng`` on scipy >= 1.15, ``random_state`` before (1.11-1.14)."""
    global _RNG_KWARG
    if _RNG_KWARG is None:
        from scipy.stats import bootstrap

        params = inspect.signature(bootstrap).parameters
        _RNG_KWARG = "rng" if "rng" in params else "random_state"
    return _RNG_KWARG


def _finite(values: Iterable[Any]) -> np.ndarray:
    out = []
    for v in values:
        if v is None or isinstance(v, bool):
            continue
        f = float(v)
        if math.isfinite(f):
            out.append(f)
    return np.asarray(out, dtype=float)


def mean_ci(values: Iterable[Any], confidence: float = 0.95, *,
            n_resamples: int = N_RESAMPLES, seed: int = SEED) -> tuple[float, float, float]:
    """``(mean, low, high)``: the mean of ``values`` and its ``confidence`` bootstrap
    interval (percentile method, ``n_resamples`` resamples, generator seeded with ``seed``).

    ``None`` and non-finite values are ignored. No values: ``(nan, nan, nan)``; one value
    ``v``: ``(v, nan, nan)`` (no interval from one seed); values all equal to ``v``:
    ``(v, v, v)``, a zero-width interval (computed without calling the bootstrap, which
    would warn about degenerate data)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    x = _finite(values)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    if x.size == 1:
        return float(x[0]), math.nan, math.nan
    if np.all(x == x[0]):
        v = float(x[0])
        return v, v, v
    from scipy.stats import bootstrap

    res = bootstrap((x,), np.mean, n_resamples=n_resamples, vectorized=True, axis=-1,
                    confidence_level=confidence, method="percentile",
                    **{_rng_kwarg(): np.random.default_rng(seed)})
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return float(np.mean(x)), low, high


def mean_ci_columns(table: np.ndarray, confidence: float = 0.95
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`mean_ci` of every column of ``table`` (rows: seeds, all finite) at once:
    ``(means, lows, highs)``. One bootstrap call resamples the rows of all columns alike, so
    each column gets exactly the interval :func:`mean_ci` gives it alone (tested); columns
    whose values are all equal get a zero-width interval, and a table of one row none."""
    x = np.asarray(table, dtype=float)
    if x.ndim != 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"table must be a finite (seeds, columns) array, got shape {x.shape}")
    mean = x.mean(axis=0)
    low, high = np.full(x.shape[1], np.nan), np.full(x.shape[1], np.nan)
    if x.shape[0] < 2 or x.shape[1] == 0:
        return mean, low, high
    flat = np.all(x == x[0], axis=0)
    low[flat] = high[flat] = x[0, flat]
    spread = ~flat
    if np.any(spread):
        from scipy.stats import bootstrap

        res = bootstrap((x[:, spread],), np.mean, n_resamples=N_RESAMPLES, vectorized=True,
                        axis=0, confidence_level=confidence, method="percentile",
                        **{_rng_kwarg(): np.random.default_rng(SEED)})
        low[spread] = res.confidence_interval.low
        high[spread] = res.confidence_interval.high
    return mean, low, high


def fmt_num(value: Any, digits: int, missing: str = "—") -> str:
    """``value`` with ``digits`` decimals and thousands separators (``10,202``, ``0.948``);
    ``missing`` for None or NaN."""
    if value is None:
        return missing
    f = float(value)
    if not math.isfinite(f):
        return missing
    s = f"{f:,.{digits}f}"
    return s.lstrip("-") if float(s.replace(",", "")) == 0 else s  # no "-0.000"


def fmt_ci(mean: Any, low: Any, high: Any, digits: int, missing: str = "—") -> str:
    """``"0.948 [0.931, 0.960]"``; just ``"0.948"`` when there is no interval (fewer than
    two values: ``low``/``high`` NaN); ``missing`` when there is no mean."""
    m = fmt_num(mean, digits, missing)
    if m == missing:
        return missing
    lo, hi = fmt_num(low, digits, ""), fmt_num(high, digits, "")
    if not lo or not hi:
        return m
    return f"{m} [{lo}, {hi}]"
