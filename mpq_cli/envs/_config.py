"""Environment settings: a dataclass of documented constants, overridable by keyword."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any, TypeVar

C = TypeVar("C")


def with_overrides(default: C, overrides: dict[str, Any], owner: str) -> C:
    """``default`` with ``overrides`` applied; an unknown name is a TypeError naming it, as
    for any unexpected keyword argument of ``owner``."""
    known = {f.name for f in fields(default)}  # type: ignore[arg-type]
    unknown = set(overrides) - known
    if unknown:
        raise TypeError(f"unknown {owner} arguments: {sorted(unknown)}")
    return replace(default, **overrides) if overrides else default  # type: ignore[type-var]
