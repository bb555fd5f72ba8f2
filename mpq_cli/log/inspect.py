"""``mpq inspect FILE [--json]``: what a run's MCAP log holds (:func:`~mpq_cli.log.reader.
summarise`), and, for a log in a run directory, how the run stands (:mod:`mpq_cli.runlock`)
and whether ``mpq recover`` has written its complete copy."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mpq_cli.cli_args import parse_args
from mpq_cli.log.reader import summarise
from mpq_cli.log.recover import RECOVERED
from mpq_cli.runlock import INCOMPLETE, KILLED, LOCK, RUNNING, live_status

__all__ = ["format_summary", "inspect_main"]


def format_summary(s: dict[str, Any]) -> str:
    """The human-readable table ``mpq inspect`` prints."""
    state = "finished" if s["finished"] else "UNFINISHED"
    if s["note"]:
        state += f"; {s['note']}"
    comp = ", ".join(s["compression"]) or "-"
    lines = [f"{s['path']}  ({state}; {s['chunks']} chunks, compression {comp})"]
    t0, t1 = s["start_time"], s["end_time"]
    if t0 is None:
        lines.append("time span: no messages")
    elif s["time_source"] == "index":
        lines.append(f"time span: experience {t0} .. {t1} (log time = experience index)")
    else:
        lines.append(f"time span: {(t1 - t0) / 1e9:.3f} s")
    width = max([len("topic")] + [len(t) for t in s["topics"]])
    lines.append(f"{'topic':<{width}}  {'messages':>8}  schema")
    for topic, info in s["topics"].items():
        lines.append(f"{topic:<{width}}  {info['count']:>8}  {info['schema'] or '-'}")
    lines.append(f"{'total':<{width}}  {s['messages']:>8}")
    lines.append("metadata: " + (", ".join(s["metadata"]) or "-"))
    status = s.get("run_status")
    if status is not None:
        note = _RUN_NOTES.get(status, status)
        if s.get("recovered"):
            note = note.split("; `mpq recover")[0] + f"; its complete copy: {s['recovered']}"
        elif s["finished"] and note.startswith(KILLED):  # the log helper outlived the run
            note = note.split("; `mpq recover")[0] + "; its log helper finished the log"
        lines.append("run: " + note.replace("RUN", str(Path(s["path"]).parent)))
    return "\n".join(lines)


_RUN_NOTES = {
    KILLED: (f"killed (summary.json says running, but no process holds its {LOCK}); "
             f"`mpq recover RUN` writes its log as a complete MCAP file"),
    RUNNING: f"running (its process holds {LOCK})",
    INCOMPLETE: (f"incomplete (summary.json says running, and there is no {LOCK} to tell "
                 f"whether its process is still there: a run of an mpq before run locks)"),
}


def _missing_log(path: Path) -> str:
    """Why ``path``, a log that is not there, is missing, as far as its run directory
    says: a run made with ``logger=off`` has config.yaml and summary.json but no run.mcap."""
    config = path.parent / "config.yaml"
    if path.name == "run.mcap" and config.is_file():
        import yaml  # with Hydra; only needed here

        try:
            logger = (yaml.safe_load(config.read_text()) or {}).get("logger")
        except (OSError, UnicodeDecodeError, AttributeError, yaml.YAMLError):
            logger = None
        if isinstance(logger, dict) and logger.get("enabled") is False:
            return (f"{path.parent}: no run.mcap: the run was made with logger=off "
                    f"(its config.yaml has logger.enabled: false); summary.json holds its "
                    f"results")
    return f"{path}: no such file"


def inspect_main(argv: Sequence[str] | None = None) -> int:
    """``mpq inspect FILE [--json]``: summarise an MCAP log. 0 on success, 2 on a bad file."""
    parser = argparse.ArgumentParser(prog="mpq inspect",
                                     description="Summarise a run's MCAP log.")
    parser.add_argument("file", help="a run.mcap (or the run directory holding it)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = parse_args(parser, argv)
    if isinstance(args, int):
        return args
    path = Path(args.file)
    if path.is_dir():
        path = path / "run.mcap"
    try:
        s = summarise(path)
        # the run's status, where the log is in a run directory (mpq_cli.runlock)
        in_run = path.name == "run.mcap" and (path.parent / "summary.json").is_file()
        s["run_status"] = live_status(path.parent) if in_run else None
        copy = path.parent / RECOVERED
        s["recovered"] = str(copy) if in_run and copy.is_file() else None
    except FileNotFoundError:
        print(f"mpq inspect: {_missing_log(path)}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"mpq inspect: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0
