"""The ``mpq`` console script: one entry point, one subcommand per job.

Output to a reader that went away (``mpq inspect RUN | head -3``) ends the command quietly
with exit status 141, the status a shell reports for a Unix tool that SIGPIPE stopped
(128 + 13), so ``set -o pipefail`` sees what it sees for ``cat``; files a command already
wrote are left as they are.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any, TextIO

from mpq_cli import __version__


def _demo(_args: argparse.Namespace) -> int:
    from mpq_cli.demo import run_demo

    run_demo()
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from mpq_cli.log import inspect_main

    return inspect_main([args.file] + (["--json"] if args.json else []))


def _recover(args: argparse.Namespace) -> int:
    from mpq_cli.log import recover_main

    return recover_main([args.run] + (["--out", args.out] if args.out is not None else []))


def _report(args: argparse.Namespace) -> int:
    from mpq_cli.report.main import report_main

    return report_main([args.dir] + (["--out", args.out] if args.out is not None else []))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mpq",
        description="On-line Q-learning with the Moving Prototypes tree approximator.",
    )
    parser.add_argument("--version", action="version", version=f"mpq {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.add_parser(
        "run", help="run an experiment (a Hydra app: mpq run env=pendulum approx=moving; "
        "mpq run --help for its options)", add_help=False)
    demo = sub.add_parser(
        "demo", help="replay the thesis's figure 3.9-3.13 walk-through on a live tree")
    demo.set_defaults(func=_demo)
    insp = sub.add_parser(
        "inspect", help="summarise a run's MCAP log (topics, counts, time span, metadata)")
    insp.add_argument("file", help="run.mcap or a run directory")
    insp.add_argument("--json", action="store_true", help="print the summary as JSON")
    insp.set_defaults(func=_inspect)
    rec = sub.add_parser(
        "recover", help="write a killed run's log as a complete MCAP file "
        "(RUN/run.recovered.mcap), leaving run.mcap as it is")
    rec.add_argument("run", metavar="RUN", help="a run directory or an .mcap file")
    rec.add_argument("--out", "-o", metavar="OUT", default=None,
                     help="the file to write (default: RUN/run.recovered.mcap)")
    rec.set_defaults(func=_recover)
    sub.add_parser(
        "reproduce", add_help=False,
        help="run every thesis experiment, then the report (mpq reproduce --help)")
    rep = sub.add_parser(
        "report", help="rebuild the thesis's tables and figures from a directory of runs "
        "(REPORT.md, Markdown/LaTeX/CSV tables, PNG/SVG figures)")
    rep.add_argument("dir", metavar="DIR", help="a directory of runs (searched recursively)")
    rep.add_argument("--out", metavar="OUT", default=None,
                     help="where to write the report (default: DIR/report)")
    rep.set_defaults(func=_report)
    return parser


EXIT_BROKEN_PIPE = 141
"""The exit status after stdout's reader went away (128 + SIGPIPE, as a shell reports it)."""


class _ReaderGone(BaseException):
    """stdout's reader went away. Not an Exception, so that no ``except Exception`` on the
    way stops it (Hydra's job runner prints a traceback for one: ``mpq run --cfg job``)."""


class _GuardedStdout:
    """``sys.stdout`` whose failed writes for a reader gone raise :class:`_ReaderGone`."""

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            raise _ReaderGone from None

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            raise _ReaderGone from None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``mpq`` subcommand; its exit status (module docstring for a closed stdout)."""
    stdout = sys.stdout
    if stdout is not None:
        sys.stdout = _GuardedStdout(stdout)  # type: ignore[assignment]
    try:
        try:
            return _dispatch(argv)
        finally:
            if sys.stdout is not None:
                sys.stdout.flush()  # a reader that went away shows here, not at exit
    except (BrokenPipeError, _ReaderGone):
        _drop_stdout(stdout)
        return EXIT_BROKEN_PIPE
    finally:
        sys.stdout = stdout


def _drop_stdout(stdout: TextIO | None) -> None:
    """Point stdout at the null device, so the interpreter's flush at exit fails no more
    (the recipe of Python's ``signal`` documentation, "Note on SIGPIPE")."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stdout.fileno())  # type: ignore[union-attr]
        os.close(devnull)
    except (AttributeError, OSError, ValueError):  # no real stdout, e.g. captured in tests
        pass


def _dispatch(argv: Sequence[str] | None) -> int:
    from mpq_cli.registry import ComponentError

    args_list = list(sys.argv[1:] if argv is None else argv)
    try:
        return _command(args_list)
    except ComponentError as exc:  # an installed package's component that cannot be read
        command = f"mpq {args_list[0]}" if args_list else "mpq"
        sys.stderr.write(f"{command}: error: {exc}\n")
        return 2


def _command(args_list: list[str]) -> int:
    if args_list and args_list[0] == "reproduce":
        from mpq_cli.reproduce import reproduce_main

        return reproduce_main(args_list[1:])
    if args_list and args_list[0] == "run":
        # everything after "run" belongs to Hydra (overrides, -m, --cfg, --help, ...)
        from mpq_cli.app import main as run_main

        return run_main(args_list[1:])
    parser = build_parser()
    args = parser.parse_args(args_list)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
