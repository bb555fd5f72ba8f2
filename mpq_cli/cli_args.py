"""Reading a subcommand's arguments the way every ``mpq`` subcommand returns: an exit code,
never a ``SystemExit`` raised through the caller."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

__all__ = ["parse_args"]


def parse_args(parser: argparse.ArgumentParser, argv: Sequence[str] | None,
               skip: int = 1) -> argparse.Namespace | int:
    """``parser``'s reading of ``argv`` (None: ``sys.argv`` less its first ``skip``), or the
    exit code argparse chose: 0 after ``--help``, 2 after its one-line usage error."""
    try:
        return parser.parse_args(list(sys.argv[skip:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
