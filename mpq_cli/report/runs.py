"""Finding and reading the runs under a directory, safely.

A run is a directory holding ``summary.json`` (written by :mod:`mpq_cli.runner`). Reading one
never executes anything from it: ``summary.json`` is parsed with :mod:`json`, ``config.yaml``
with ``yaml.safe_load`` (plain data; no config object is instantiated), and ``run.mcap`` only
through the ``mcap`` reader (the figures read it with :func:`mpq_cli.log.read_messages`). A
run that cannot be used — unreadable or invalid ``summary.json``, a status other than
``complete``, missing fields, no finite number for its environment's headline result
(``eval.<headline>`` of :mod:`mpq_cli.registry`: the seller's ``fraction_of_best``, ...) —
becomes a :class:`Problem` with its path and the reason, and is left out of every table and
figure, since they are all built from :func:`load_runs`'s runs. A run whose summary still
says ``running`` is "killed" when no process holds its ``run.lock``.

Symlinked runs and sweeps under the directory are followed, the real folders before the
links, and each folder (so each run) is read once, by its resolved path. A link to a folder
that holds it (``loop -> ..``) is not followed: it becomes a :class:`Problem` that is no run
(``Problem.run`` False) and a logged warning.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mpq_cli import registry as R
from mpq_cli.log import is_complete
from mpq_cli.runlock import INCOMPLETE, KILLED, LOCK, RUNNING, live_status

__all__ = ["CAPACITY_EXPERIMENTS", "CENT_EXPERIMENTS", "Problem", "Run", "finite_number",
           "flat_settings", "load_runs"]


def finite_number(v: Any) -> float | None:
    """``v`` as a float if it is a finite JSON number (not a bool), else None."""
    if v is None or isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def flat_settings(node: Any, prefix: str = "") -> dict[str, str]:
    """A nested config as ``{"approx.capacity": "400", ...}``, each value as sorted JSON
    (so settings compare by their text)."""
    if isinstance(node, dict):
        out: dict[str, str] = {}
        for k, v in node.items():
            out.update(flat_settings(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: json.dumps(node, sort_keys=True, default=str)}

CAPACITY_EXPERIMENTS = ("capacity", "capacity_table", "capacity_pendulum")
"""The experiment labels of the capacity study (``mpq_cli.report.capacity``), which the
thesis's tables and figures leave to it."""

CENT_EXPERIMENTS = ("seller_10cent", "seller_10cent_table")
"""The experiment labels of the 10-cent seller (thesis 4.1.6; ``seller_10cent`` in
``mpq_cli.report.tables``), which Table 4.1 and the figures leave to its own table."""

log = logging.getLogger(__name__)

# the C parser where PyYAML has it: both are safe loaders (plain data, nothing executed)
_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

REQUIRED = ("env", "approx", "seed", "experiences", "tuples_max", "wall_time_s", "status",
            "eval")


@dataclass
class Run:
    """One finished run: its directory, ``summary.json`` and resolved ``config.yaml``."""

    path: Path
    """The run directory."""
    summary: dict[str, Any]
    config: dict[str, Any] = field(default_factory=dict)
    """``config.yaml`` as plain data ({} if absent)."""

    @property
    def env(self) -> str:
        return str(self.summary["env"])

    @property
    def approx(self) -> str:
        return str(self.summary["approx"])

    @property
    def seed(self) -> int:
        return int(self.summary["seed"])

    @property
    def experiment(self) -> str | None:
        e = self.summary.get("experiment")
        return None if e is None else str(e)

    @property
    def eval(self) -> dict[str, Any]:
        return dict(self.summary.get("eval") or {})

    @property
    def capacity_study(self) -> bool:
        """Whether the run belongs to the capacity study (``CAPACITY_EXPERIMENTS``)."""
        return self.experiment in CAPACITY_EXPERIMENTS

    @property
    def own_table(self) -> bool:
        """Whether the run belongs to a study with a table and figure of its own (the
        capacity study, the 10-cent seller), which the thesis's figures leave out."""
        return self.capacity_study or self.experiment in CENT_EXPERIMENTS

    @property
    def tuning(self) -> str | None:
        """The per-problem settings file the run composed (``tuning/<env>_<approx>.yaml``),
        None when there was none, or ``"not recorded"`` for a summary from before the label
        existed."""
        if "tuning" not in self.summary:
            return "not recorded"
        t = self.summary["tuning"]
        return None if t is None else str(t)

    def setting(self, dotted: str, default: Any = None) -> Any:
        """A value of the resolved config by dotted key (``"approx.batch_size"``)."""
        node: Any = self.config
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                return default
            node = node[part]
        return node

    @property
    def mcap(self) -> Path | None:
        p = self.path / "run.mcap"
        return p if p.is_file() else None


@dataclass
class Problem:
    """A run left out of the report, and why."""

    path: Path
    reason: str
    run: bool = True
    """False for a path that is no run but was passed over (a symlink loop)."""


_SKIPPED_DIRS = (".hydra",)
"""Folders never searched for runs (Hydra's copy of a job's config)."""


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _folders(base: Path, skip: Collection[Path] = ()) -> tuple[list[Path], list[Problem]]:
    """Every folder under ``base`` (itself included) once, sorted, as found under ``base``
    (through a symlink if only a link leads there), and the symlinks not followed because
    they lead to a folder that holds them. The real tree is walked first, then each link
    found (in order, links found inside a link's tree after it), so that a folder that is
    both under ``base`` and linked to is read under its own path. ``skip``: folders (by
    resolved path) not searched, e.g. the report's own output."""
    skipped = {Path(p).resolve() for p in skip}
    seen: set[Path] = set()
    found: list[Path] = []
    loops: list[Problem] = []
    links: list[Path] = []
    tops = [base]
    while tops:
        for dirpath, dirnames, _ in os.walk(tops.pop(0)):  # links are not followed here
            here = Path(dirpath)
            real = here.resolve()
            if real in seen or real in skipped:
                dirnames[:] = []
                continue
            seen.add(real)
            found.append(here)
            keep = []
            for name in sorted(dirnames):
                if name in _SKIPPED_DIRS:
                    continue
                if (here / name).is_symlink():
                    links.append(here / name)
                else:
                    keep.append(name)
            dirnames[:] = keep
        while links and not tops:
            link = links.pop(0)
            try:
                target = link.resolve(strict=True)
            except (OSError, RuntimeError) as exc:  # dangling, or a loop of links themselves
                if isinstance(exc, FileNotFoundError):
                    log.debug("%s: a dangling symlink, not followed", link)
                    continue
                target = None
            if target is not None and not target.is_dir():
                continue  # a link to a file: not a folder of runs
            holders = [a.resolve() for a in (link.parent, *link.parent.parents)
                       if _inside(a, base)]
            if target is None or any(_inside(h, target) for h in holders):
                why = ("a symlink loop: the link leads back to itself; not followed"
                       if target is None else
                       f"a symlink loop: it points to {os.readlink(link)}, a folder that "
                       f"holds it; not followed")
                log.warning("%s: %s", link, why)
                loops.append(Problem(link, why, run=False))
            elif target in seen or target in skipped:
                log.debug("%s: leads to %s, already read", link, target)
            else:
                tops.append(link)
    return sorted(found), loops


def _headline(env: str, results: dict[str, Any]) -> str | None:
    """Why a complete run's evaluation is no result: no finite number for its env's
    headline (None if it has one, or if the env is not registered, so its key is unknown)."""
    spec = R.ENVS.get(env)
    if spec is None:
        return None
    key = spec.headline
    if key not in results:
        return f"no headline result: eval.{key} is missing" + ("" if results else
                                                              " (eval is empty)")
    v = results[key]
    if finite_number(v) is not None:
        return None
    what = ("null" if v is None else "NaN" if isinstance(v, float) and math.isnan(v) else
            str(v) if isinstance(v, float) else
            f"not a number ({json.dumps(v, default=str)[:40]})")
    return f"no headline result: eval.{key} is {what}"


def _unfinished(d: Path, status: Any) -> str:
    """Why a run whose summary says ``status`` (not "complete") is left out; one that says
    "running" is told apart by its run lock (:mod:`mpq_cli.runlock`)."""
    if status == RUNNING:
        now = live_status(d)
        if now == KILLED:
            why = (f"killed: status {status!r}, but no process holds its {LOCK} (killed "
                   f"outright, e.g. SIGKILL or out of memory)")
            log = d / "run.mcap"
            if log.is_file() and not is_complete(log):
                why += "; `mpq recover` writes a complete copy of its run.mcap"
            return why
        if now == RUNNING:
            return f"still running: its process holds {LOCK}"
        if now == INCOMPLETE:
            return (f"incomplete: status {status!r}, and no {LOCK} to tell whether its "
                    f"process is still there (a run of an mpq before run locks)")
        return f"unfinished: status {status!r} when read, then {now!r}"
    return f"unfinished: status {status!r}"


def _check(summary: Any, d: Path) -> str | None:
    if not isinstance(summary, dict):
        return "summary.json is not a JSON object"
    missing = [k for k in REQUIRED if k not in summary]
    if missing:
        return f"summary.json lacks {', '.join(missing)}"
    status = summary["status"]
    if status != "complete":
        return _unfinished(d, status)
    if not isinstance(summary["eval"], dict):
        return "summary.json has no evaluation"
    for k in ("experiences", "tuples_max", "wall_time_s", "seed"):
        v = summary[k]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return f"summary.json: {k} is not a number ({v!r})"
    return _headline(str(summary["env"]), summary["eval"])


def load_runs(root: str | Path, skip: Collection[Path] = ()
              ) -> tuple[list[Run], list[Problem]]:
    """Every usable run under ``root`` (sorted by path) and every run left out, with why.
    A directory with ``run.mcap`` or ``config.yaml`` but no ``summary.json`` is a problem
    too (a run that never started or lost its summary), and so is a symlink loop (one that
    is no run). Symlinks are followed, each folder read once (module docstring); the
    folders ``skip`` are not searched."""
    base = Path(root)
    runs: list[Run] = []
    problems: list[Problem] = []
    folders, loops = _folders(base, skip)
    seen: set[Path] = set()
    for d in folders:
        path = d / "summary.json"
        if not path.is_file():
            continue
        seen.add(d)
        try:
            summary = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            problems.append(Problem(d, f"summary.json is unreadable ({type(exc).__name__}: "
                                       f"{' '.join(str(exc).split())})"))
            continue
        why = _check(summary, d)
        if why:
            problems.append(Problem(d, why))
            continue
        config: dict[str, Any] = {}
        cfg_path = d / "config.yaml"
        if cfg_path.is_file():
            try:
                loaded = yaml.load(cfg_path.read_text(), Loader=_SafeLoader)
                config = loaded if isinstance(loaded, dict) else {}
            except (OSError, yaml.YAMLError) as exc:
                problems.append(Problem(d, f"config.yaml is unreadable ({type(exc).__name__})"))
                continue
        runs.append(Run(d, summary, config))
    for marker in ("run.mcap", "config.yaml"):
        for d in folders:
            if d in seen or not (d / marker).is_file():
                continue
            seen.add(d)
            problems.append(Problem(d, "no summary.json (the run never finished starting)"))
    return runs, problems + loops
