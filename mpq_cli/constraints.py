"""Validation by declared constraints, in the manner of scikit-learn's
``_parameter_constraints``: every config dataclass lists, per field, the values it allows
(``constraints``, a class variable), and :func:`check` holds an instance to them in one
place. A value outside them is a :class:`FieldError`, which carries the field's name, so
the config layer writes ``approx.capacity: must be ...`` from the error's fields, never by
reading its message. Rules that tie fields together, or a field to the problem (a capacity
below ``2**d``), raise the same error naming the field they blame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

__all__ = ["STEP_SIZE", "UNIT", "Constraint", "FieldError", "Interval", "Options", "check",
           "check_value", "declared", "setting"]


class FieldError(ValueError):
    """A value a field does not allow: ``key`` (the field, dotted inside nested settings, an
    index as ``bounds[1]``) and ``problem`` ("must be an integer >= 1, got 0").

    ``group`` is None for a field of the settings being checked; the config layer then
    puts that section's name in front. Where a rule of one section blames another's key
    (the seller's grid blames ``approx.batch_size``), ``group`` names that section."""

    def __init__(self, key: str, problem: str, group: str | None = None) -> None:
        self.key = key
        self.problem = problem
        self.group = group
        super().__init__(f"{self.where}: {problem}")

    @property
    def where(self) -> str:
        """The key as the config writes it: ``group.key``, or ``key`` alone."""
        return f"{self.group}.{self.key}" if self.group else self.key


@dataclass(frozen=True)
class Interval:
    """Numbers of ``kind`` between ``low`` and ``high`` (None: unbounded on that side);
    ``closed`` says which ends belong. A float must also be finite; a bool is no number.
    ``none``: None is allowed as well (an optional setting)."""

    kind: type[int] | type[float]
    low: float | None = None
    high: float | None = None
    closed: Literal["both", "left", "right", "neither"] = "both"
    none: bool = False

    def allows(self, value: Any) -> bool:
        if value is None:
            return self.none
        if isinstance(value, bool):
            return False
        if self.kind is int:
            if not isinstance(value, int | np.integer):
                return False
        elif not isinstance(value, int | float | np.integer | np.floating) or not math.isfinite(
                value):
            return False
        if self.low is not None:
            if value < self.low or (value == self.low and self.closed in ("right", "neither")):
                return False
        if self.high is not None:
            if value > self.high or (value == self.high and self.closed in ("left", "neither")):
                return False
        return True

    def __str__(self) -> str:
        what = "an integer" if self.kind is int else "a finite number"
        low_in = self.closed in ("both", "left")
        high_in = self.closed in ("both", "right")
        if self.low is not None and self.high is not None:
            text = (f"{'a number' if self.kind is float else what} in "
                    f"{'[' if low_in else '('}{self.low:g}, {self.high:g}{']' if high_in else ')'}")
        elif self.low is not None:
            text = f"{what} {'>=' if low_in else '>'} {self.low:g}"
        elif self.high is not None:
            text = f"{what} {'<=' if high_in else '<'} {self.high:g}"
        else:
            text = what
        return f"{text} or null" if self.none else text


@dataclass(frozen=True)
class Options:
    """One of ``values`` (compared with ``==``)."""

    values: tuple[Any, ...]

    def allows(self, value: Any) -> bool:
        return any(value == v and type(value) is type(v) for v in self.values)

    def __str__(self) -> str:
        return "one of " + ", ".join(repr(v) for v in self.values)


Constraint = Interval | Options
"""What one field allows."""

STEP_SIZE = Interval(float, 0, 1, closed="right")
"""A step size ``alpha``: in (0, 1]."""
UNIT = Interval(float, 0, 1)
"""A probability or a discount rate ``gamma``: in [0, 1]."""


def check_value(name: str, value: Any, constraint: Constraint) -> Any:
    """``value`` if ``constraint`` allows it, else a :class:`FieldError` naming ``name``."""
    if not constraint.allows(value):
        raise FieldError(name, f"must be {constraint}, got {value!r}")
    return value


def check(config: Any, constraints: Mapping[str, Constraint] | None = None) -> None:
    """Hold every field ``constraints`` names (by default the class's own ``constraints``)
    to what it allows, in the order they are declared; the first that is not allowed is a
    :class:`FieldError` naming it."""
    declared = type(config).constraints if constraints is None else constraints
    for name, constraint in declared.items():
        check_value(name, getattr(config, name), constraint)


def setting(default: Any, allows: Constraint, kernel: str | None = None) -> Any:
    """A dataclass field with its default and what it allows, declared together (and, for
    the tree's settings, which of the kernels' arrays reads it: ``approx/tree_config.py``);
    :func:`declared` collects the constraints of a class's fields."""
    return field(default=default, metadata={"allows": allows, "kernel": kernel})


def declared(cls: type) -> dict[str, Constraint]:
    """The constraints of ``cls``'s fields declared with :func:`setting`, in field order:
    a class's ``constraints``."""
    return {f.name: f.metadata["allows"] for f in fields(cls) if "allows" in f.metadata}
