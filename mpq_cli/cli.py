"""The ``mpq`` console script: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from mpq_cli import __version__


def _demo(_args: argparse.Namespace) -> int:
    from mpq_cli.demo import run_demo

    run_demo()
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from mpq_cli.mcaplog import inspect_main

    return inspect_main([args.file] + (["--json"] if args.json else []))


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


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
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
