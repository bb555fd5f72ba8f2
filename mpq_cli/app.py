"""``mpq run``: the ``@hydra.main`` application, reached from the ``mpq`` console script.

Every Hydra flag works (overrides, ``-m``, ``--cfg job``, ``--help``, ``--info``, launchers,
sweepers). Before Hydra starts, every job the command line describes (each combination of a
sweep, including an experiment file's ``hydra.sweeper.params``) is composed, validated and
built once, so a bad value stops the command with exit code 2 and one line naming the key,
before any run directory exists.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib.resources
import logging
import re
import shutil
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from omegaconf import DictConfig, OmegaConf

from mpq_cli import config as config_module
from mpq_cli.config import ConfigError, moved, one_line, register
from mpq_cli.runlock import CLAIM, ClaimHeld, DirClaim
from mpq_cli.sweep import JOBS


def _conf_dir() -> Path:
    try:  # the package data mpq_cli.conf: inside the wheel, or conf/ of an editable checkout
        return Path(str(importlib.resources.files("mpq_cli.conf")))
    except ModuleNotFoundError:  # a checkout put on sys.path without installing it
        return Path(__file__).resolve().parent.parent / "conf"


CONF_DIR = _conf_dir()
"""The config tree (``conf/`` of the repository, with ``experiments/`` as its ``experiment``
group), found with ``importlib.resources`` wherever the package is installed."""

EXIT_CONFIG = 2
EXIT_INTERRUPTED = 130

# Hydra flags that print and exit without running anything: no pre-flight needed.
_INFO_FLAGS = ("help", "hydra_help", "info", "shell_completion")


def _fail(msg: str) -> None:
    sys.stderr.write(f"mpq run: error: {msg}\n")
    raise SystemExit(EXIT_CONFIG)


# ------------------------------------------------------------------------------ pre-flight
# Hydra's launcher plugins the [cluster] extra installs, by the name of their config
_CLUSTER_LAUNCHERS = ("submitit_local", "submitit_slurm", "ray", "ray_aws")


def _override_message(exc: BaseException, overrides: Sequence[str]) -> str:
    """One line for an override Hydra's grammar cannot read, naming it and what to do."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    parser = OverridesParser.create()
    for line in overrides:
        try:
            parser.parse_overrides([line])
        except OverrideParseException as one:
            bad, why = line, one
            break
    else:
        return one_line(exc)
    key, eq, value = bad.partition("=")
    if not eq:  # a shell split a value at a space: 'hydra.run.dir=a b' gives 'b' alone
        return (f"{bad!r} is not key=value: quote a value with spaces as a whole, "
                f"e.g. 'hydra.run.dir=\"my runs/one\"'")
    if "LexerNoViableAlt" in str(why) or "token recognition error" in str(why):
        # a character Hydra's grammar has no rule for (a non-ASCII letter, ...)
        return (f"{key.lstrip('+~')}: Hydra cannot read {value!r} unquoted; quote the "
                f"value: '{key}=\"{value}\"'")
    return f"{key.lstrip('+~')}: cannot parse {bad!r}: {one_line(why)}"


def hydra_message(exc: BaseException, overrides: Sequence[str] = ()) -> str:
    """One line for a Hydra composition error: the key (or group) first, then what is wrong
    and, for an unknown key or option, what is allowed."""
    from hydra.errors import MissingConfigException, OverrideParseException

    if isinstance(exc, OverrideParseException):
        return _override_message(exc, overrides)
    m = re.search(r"Could not (?:load|find) 'hydra/launcher/([^']+)'", str(exc))
    if m and m.group(1) in _CLUSTER_LAUNCHERS:
        inc = re.search(r"In 'hydra/launcher/([^']+)'", str(exc))
        name = inc.group(1) if inc else m.group(1)
        return (f"hydra/launcher={name} needs Hydra's {m.group(1)} launcher, which is not "
                f"installed: pip install 'mpq[cluster]'")
    if isinstance(exc, MissingConfigException):
        m = re.search(r"Could not find '([^']+)/([^'/]*)'", str(exc))
        if m:
            group, name = m.groups()
            options = sorted(o for o in (exc.options or []) if not o.startswith("base_"))
            where = (f"choose one of {', '.join(options)}" if options
                     else f"no {group} options are installed")
            what = f"unknown option {name!r}" if name else "no option given"
            return f"{group}: {what}; {where}"
    # an unknown key: set by an override (the cause is OmegaConf's error, with the schema
    # as its object_type) or by a config file (Hydra's text names the file, the key and the
    # schema's class, which mpq_cli.config holds by name)
    cause = exc.__cause__
    source: BaseException = cause if cause is not None and "full_key:" in str(cause) else exc
    text = str(source)
    found = re.search(r"not in .*?full_key: (\S+)", text, re.S)
    if found:
        key = found.group(1)
        file = re.match(r"In '([^']+)'", str(exc)) if source is exc else None
        where = f" (set in {file.group(1)})" if file else ""
        given = [o.partition("=")[2] for o in overrides if _key(o) == key]
        gone = moved(key, given[-1] if given else None)  # a key that is gone: its heir
        if gone is not None:
            return gone + where
        named = re.search(r"object_type=(\w+)", text)
        obj = getattr(source, "object_type", None) or (
            getattr(config_module, named.group(1), None) if named else None)
        if dataclasses.is_dataclass(obj):
            allowed = ", ".join(f.name for f in dataclasses.fields(obj))
            return f"{key}: unknown key; allowed here: {allowed}{where}"
    if source is cause:
        return one_line(cause)
    return one_line(exc)


def _sweep_params(primary: DictConfig) -> list[str]:
    """An experiment's ``hydra.sweeper.params`` as ``key=value`` overrides."""
    try:
        params = primary.hydra.sweeper.get("params") or {}
    except Exception:  # noqa: BLE001 - a sweeper without params
        return []
    return [f"{k}={v}" for k, v in params.items()]


def _jobs(overrides: list[str], multirun: bool, config_name: str) -> list[list[str]]:
    """The override list of every job the command line describes."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    from mpq_cli.hydra_hooks import split_sweep

    parser = OverridesParser.create()
    parsed = parser.parse_overrides(overrides)
    if not multirun:
        sweeps = [o.input_line for o in parsed if o.is_sweep_override()]
        if sweeps:
            raise ConfigError(f"{sweeps[0]}: a sweep needs -m (--multirun)")
        return [overrides]
    loader = GlobalHydra.instance().config_loader()
    primary = loader.load_configuration(config_name, overrides, run_mode=RunMode.MULTIRUN)
    combined = parser.parse_overrides(_sweep_params(primary) + overrides)
    return split_sweep(combined)


class Preflight(NamedTuple):
    """What pre-flight found: the number of jobs, whether they are a sweep (``-m``), and the
    directory the command will write (``hydra.run.dir`` or ``hydra.sweep.dir``, resolved;
    None where nothing is written or only a job can resolve it)."""

    n_jobs: int
    multirun: bool
    dir_key: str = "hydra.run.dir"
    target: Path | None = None
    echo: bool = False
    """The launcher runs the jobs where their stderr is not ours (submitit's): the
    launching process says their ``[k/N]`` lines (:class:`~mpq_cli.sweep.Echo`)."""
    workers: int | None = None
    """The loky worker processes the sweep's launcher starts (None: none), which
    :func:`~mpq_cli.workers.forked_workers` starts ready."""
    mode: Any = None
    """The config's ``hydra.mode`` (None unless it sets one), which ``@hydra.main`` would
    compose the config once more to read (:func:`~mpq_cli.hydra_hooks.mode_known`)."""


def preflight(argv: Sequence[str]) -> Preflight:
    """Compose, validate and build every job ``argv`` describes (:class:`Preflight`). A
    problem exits with code 2 and one line on stderr."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from mpq_cli.config import check_unread, validate
    from mpq_cli.hydra_hooks import (
        args_parser,
        compose_ahead,
        load_copying,
        plain_seed,
        sweep_hydra_overrides,
        task_name,
        task_overrides,
    )
    from mpq_cli.resume import may_resume
    from mpq_cli.runner import build
    from mpq_cli.workers import in_process, loky_processes

    args = args_parser().parse_args(list(argv))
    if any(getattr(args, f, False) for f in _INFO_FLAGS):
        return Preflight(0, False)
    modes = [flag for flag, on in (("--run", args.run), ("-m/--multirun", args.multirun),
                                   ("--cfg", args.cfg), ("--info", args.info)) if on]
    if len(modes) > 1:
        _fail(f"{' and '.join(modes)} cannot be combined (Hydra runs one mode at a time; "
              f"--cfg shows one job's config: give it a single value per key, without -m)")
    given = [o for o in args.overrides if _key(o).split(".")[0] == "reproduce"]
    if given:  # an experiment file's section for mpq reproduce, not a setting of a run
        _fail(f"{_key(given[0])}: read by mpq reproduce from the experiment file, not a "
              f"setting of mpq run; give the settings themselves (its quick overrides, say)")
    conf = Path(args.config_dir).resolve() if args.config_dir else CONF_DIR
    name = args.config_name or "config"
    seen: set[tuple[str, ...]] = set()
    presets: dict[tuple[str, ...], DictConfig] = {}
    ports: dict[int, int] = {}  # jobs serving the live view on each fixed port
    # what building says (warnings, notes) the run itself says again, in its log
    quiet = logging.getLogger("mpq_cli")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        with initialize_config_dir(config_dir=str(conf), version_base="1.3", job_name="mpq"):
            jobs = _jobs(list(args.overrides), bool(args.multirun), name)
            if not jobs:
                raise ConfigError(_empty_sweep(list(args.overrides)))
            for job in jobs:
                _check_experiment_env(job, conf)
            first = compose(name, overrides=jobs[0], return_hydra_config=True)
            hydra_cfg = first.hydra
            if args.multirun:
                _check_launcher(hydra_cfg)
            if not args.multirun and not args.cfg:  # --cfg shows one job's config anyway
                _check_not_a_sweep(hydra_cfg, list(args.overrides))
            dir_key = "hydra.sweep.dir" if args.multirun else "hydra.run.dir"
            section = hydra_cfg.sweep if args.multirun else hydra_cfg.run
            raw = OmegaConf.to_container(section, resolve=False)
            assert isinstance(raw, dict)
            check_output_dir(dir_key, str(raw["dir"]))
            target = _resolved(first, dir_key)
            if target is not None and not (args.multirun and may_resume(target)):
                check_unused(dir_key, target, bool(args.multirun))
            live: dict[tuple[str, ...], int | None] = {}  # each job's fixed live port
            launcher, mode = hydra_cfg.get("launcher") or {}, hydra_cfg.get("mode")
            # a sweep whose jobs run in this process (mpq reproduce's lanes) copies the jobs
            # composed here instead of composing each once more (0.1-0.2 s each)
            ahead = None
            if args.multirun and in_process(launcher):
                given = [f"{dir_key}={_quoted(str(target))}"] if target is not None else []
                ahead = sweep_hydra_overrides([*args.overrides, *given], mode)
                job_name = task_name(task)
            loader = GlobalHydra.instance().config_loader()
            for job in jobs:
                key = tuple(sorted(o for o in job if not o.startswith("seed=")))
                if key in live:
                    _count_port(live[key], ports)
                if key in seen and all(plain_seed(o) for o in job if o.startswith("seed=")):
                    # only a valid seed differs from a job already composed and built: a
                    # composition costs 0.1-0.2 s, and most sweeps are over seeds
                    continue
                # a job that differs from one composed already only by the values of plain
                # key=value overrides is a copy of it with those applied (hydra_hooks)
                if job is jobs[0]:  # composed already (0.1-0.2 s a composition)
                    cfg = first if ahead is not None else load_copying(
                        loader, first, [], job, lambda: first)  # kept for the copies
                elif ahead is not None:
                    cfg = compose_ahead(loader, name, ahead, task_overrides(job), job_name,
                                        first)
                else:
                    cfg = load_copying(loader, first, [], job, functools.partial(
                        compose, name, overrides=job, return_hydra_config=True))
                if key in seen:
                    validate(cfg)
                    continue
                seen.add(key)
                settings = validate(cfg)
                lg = settings.logger
                live[key] = lg.live_port if lg.live and lg.live_port != 0 else None
                _count_port(live[key], ports)
                check_unread(cfg, _preset(name, cfg.hydra.runtime.choices, presets), settings)
                build(settings)
            shared = [p for p, n in ports.items() if n > 1]
            if shared:
                raise ConfigError(
                    f"logger.live_port: {ports[shared[0]]} jobs of the sweep would each serve "
                    f"the live view on port {shared[0]}, and all but one would fail; use "
                    f"logger.live_port=0 (each job takes a free port and logs it)")
    except ConfigError as exc:
        _fail(str(exc))
    except Exception as exc:  # noqa: BLE001 - Hydra's composition errors, one line each
        _fail(hydra_message(exc, list(args.overrides)))
    finally:
        quiet.setLevel(level)
    target_class = str(launcher.get("_target_", ""))
    return Preflight(len(jobs), bool(args.multirun), dir_key, None if args.cfg else target,
                     bool(args.multirun) and "submitit" in target_class,
                     loky_processes(launcher) if args.multirun and len(jobs) > 1 else None,
                     mode)


def _count_port(port: int | None, ports: dict[int, int]) -> None:
    if port is not None:
        ports[port] = ports.get(port, 0) + 1


def _empty_sweep(overrides: list[str]) -> str:
    """The line for a sweep that describes no job: the override whose values are none."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    for o in OverridesParser.create().parse_overrides(overrides):
        if o.is_sweep_override() and not list(o.sweep_string_iterator()):
            values = (o.input_line or "").split("=", 1)[-1]
            return (f"{o.get_key_element()}: the sweep {values} has no values; a sweep needs "
                    f"at least one")
    return "the sweep describes no job"


# Launcher settings that count workers, and the least each allows (joblib's n_jobs: any
# integer but 0, where -1 is every core)
_WORKER_COUNTS = {"array_parallelism": 1, "tasks_per_node": 1, "nodes": 1, "cpus_per_task": 1,
                  "max_num_timeout": 0}


def _check_launcher(hydra_cfg: DictConfig) -> None:
    """ConfigError for a launcher worker count that no launcher could start with, before a
    sweep directory exists."""
    launcher = hydra_cfg.get("launcher") or {}
    if "n_jobs" in launcher:
        n = launcher.get("n_jobs")
        if not isinstance(n, int) or isinstance(n, bool) or n == 0:
            raise ConfigError(f"hydra.launcher.n_jobs: must be a whole number other than 0 "
                              f"(the jobs run at once; -1: one per core), got {n!r}")
    for key, low in _WORKER_COUNTS.items():
        n = launcher.get(key) if key in launcher else None
        if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < low):
            raise ConfigError(f"hydra.launcher.{key}: must be a whole number >= {low}, "
                              f"got {n!r}")


# the groups whose choice makes a preset; a value any other override or an experiment sets
# is the user's
_PRESET_GROUPS = ("env", "approx", "protocol", "agent")


def _preset(name: str, choices: DictConfig,
            cache: dict[tuple[str, ...], DictConfig]) -> DictConfig:
    """The config the same group choices compose to with no value set (tuning files
    follow env and approx): what an unread setting is compared with."""
    from hydra import compose

    overrides = tuple(f"{g}={choices[g]}" for g in _PRESET_GROUPS)
    if overrides not in cache:
        cache[overrides] = compose(name, overrides=list(overrides))
    return cache[overrides]


def _check_not_a_sweep(hydra_cfg: DictConfig, overrides: list[str]) -> None:
    """ConfigError if the config sweeps (an experiment's ``hydra.sweeper.params``) over a key
    the command line does not pin to one value, and ``-m`` is missing: without it Hydra
    would run one job and ignore the grid."""
    params = hydra_cfg.sweeper.get("params") or {}
    pinned = {_key(o) for o in overrides}
    open_keys = [k for k in params if _key(str(k)) not in pinned]
    if open_keys:
        experiment = hydra_cfg.runtime.choices.get("experiment")
        what = f"experiment={experiment}" if experiment else "the config"
        raise ConfigError(
            f"{what} is a sweep over {', '.join(map(str, open_keys))} (hydra.sweeper.params): "
            f"add -m to run it (mpq run -m {' '.join(overrides)}), or give each of those keys "
            f"one value for a single run")


def _key(override: str) -> str:
    """The key or group an override sets, without Hydra's ``+``/``~``/``++`` prefix."""
    return override.split("=", 1)[0].lstrip("+~")


def _check_experiment_env(job: Sequence[str], conf: Path) -> None:
    """ConfigError if a job chooses an env other than the one its experiment file fixes
    (``override /env: X`` in its defaults): Hydra lets the command line win, and the run
    would carry the experiment's name on another problem."""
    chosen = {_key(o): o.split("=", 1)[1] for o in job if "=" in o}
    experiment, env = chosen.get("experiment"), chosen.get("env")
    if not experiment or not env or experiment == "null":
        return
    path = conf / "experiment" / f"{experiment}.yaml"
    try:
        loaded = OmegaConf.load(path)
    except (OSError, ValueError):
        return  # composition has read it already, or says why it cannot
    defaults = loaded.get("defaults") if isinstance(loaded, DictConfig) else None
    fixed = next((str(d[k]) for d in defaults or [] if isinstance(d, DictConfig) for k in d
                  if str(k).split()[-1].lstrip("/") == "env"), None)
    if fixed is not None and fixed != env:
        raise ConfigError(f"env={env}: experiment={experiment} is an env={fixed} experiment "
                          f"(experiments/{experiment}.yaml); drop env={env}, or choose an "
                          f"experiment of env={env}")


def _resolved(cfg: DictConfig, key: str) -> Path | None:
    """Where ``key`` (``hydra.run.dir`` or ``hydra.sweep.dir``) of a config composed with its
    Hydra section points, or None when that cannot be told before Hydra runs."""
    from hydra.core.hydra_config import HydraConfig

    hc = HydraConfig.instance()
    saved = hc.cfg
    try:
        hc.set_config(cfg)  # for ${hydra:runtime.choices.env} and the like
        return Path(str(OmegaConf.select(cfg, key, throw_on_resolution_failure=True)))
    except Exception:  # noqa: BLE001 - an interpolation only a job has (hydra.job.num)
        return None
    finally:
        hc.cfg = saved


def claim_dir(key: str, target: Path, what: str, multirun: bool = False) -> DirClaim:
    """Claim ``target`` for this command before anything writes into it (one writer per
    directory, :class:`~mpq_cli.runlock.DirClaim`), then check again that it holds no run
    (or sweep): another command may have finished one there since pre-flight. A
    ConfigError names ``key`` and leaves every file as it was."""
    created = not target.exists()
    try:
        target.mkdir(parents=True, exist_ok=True)
        claim = DirClaim(target / CLAIM, what)
    except ClaimHeld as exc:
        raise ConfigError(f"{key}: {target}: {exc}; runs are never overwritten: choose "
                          f"another {key}") from None
    except OSError as exc:
        raise ConfigError(f"{key}: cannot make {target}: {_os_reason(exc)}") from None
    from mpq_cli.resume import may_resume

    try:
        if not (multirun and may_resume(target)):  # mpq reproduce resuming its own sweep
            check_unused(key, target, multirun)
    except ConfigError:
        claim.release()
        if created:
            with contextlib.suppress(OSError):
                target.rmdir()
        raise
    return claim


def _quoted(value: str) -> str:
    """``value`` as a quoted string of Hydra's override grammar."""
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def check_unused(key: str, target: Path, multirun: bool) -> None:
    """ConfigError if ``target`` already holds a run (or, for a sweep, a sweep or a run in
    one of its folders). Checked before Hydra writes anything: Hydra would rewrite
    ``.hydra/`` (and ``multirun.yaml``) of the run it then refuses."""
    from mpq_cli.runner import MCAP, SUMMARY

    if not target.is_dir():
        return
    held = [target / n for n in (SUMMARY, MCAP) if (target / n).exists()]
    if multirun:
        held += [target / n for n in ("multirun.yaml", JOBS) if (target / n).exists()]
        held += sorted(p for n in (SUMMARY, MCAP) for p in target.glob(f"*/{n}"))
    if held:
        what = "sweep" if multirun and held[0].parent == target and held[0].name not in (
            SUMMARY, MCAP) else "run"
        raise ConfigError(f"{key}: {target} already holds a {what} ({held[0]}); runs are "
                          f"never overwritten: choose another {key}")


def _os_reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}" + (f" ({exc.filename})" if exc.filename else "")
    return one_line(exc)


def _static_prefix(pattern: str) -> Path:
    """The part of a run or sweep directory pattern before its first interpolation."""
    head = pattern.split("${", 1)[0]
    return Path(head if "${" not in pattern else head.rsplit("/", 1)[0] or ".")


def check_output_dir(key: str, pattern: str) -> None:
    """ConfigError unless a directory can be made where ``pattern`` (``hydra.run.dir`` or
    ``hydra.sweep.dir``) points: its nearest existing ancestor must be a folder we can
    create a folder in. The probe leaves nothing behind."""
    import tempfile

    target = _static_prefix(pattern).expanduser()
    probe = target.absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{key}: cannot make {target}: {probe} is not a folder")
    if target.exists() and target.is_dir():
        probe = target
    try:
        Path(tempfile.mkdtemp(prefix=".mpq-probe-", dir=probe)).rmdir()
    except OSError as exc:
        raise ConfigError(f"{key}: cannot make {target}: {exc.strerror or exc} "
                          f"(in {probe})") from None


# ------------------------------------------------------------------------------ the app
def _remove_if_empty(out: Path) -> None:
    """Remove a run directory that holds nothing but Hydra's own files."""
    if not out.is_dir():
        return
    if all(p.name in (".hydra", "run.log", CLAIM) or p.name.endswith(".log")
           for p in out.iterdir()):
        shutil.rmtree(out, ignore_errors=True)


def tuning_file(choice: str | None) -> str | None:
    """The per-problem settings file a job composed, as ``tuning/<env>_<approx>.yaml``, or
    None. Hydra names the ``tuning`` option ``<env>_<approx>`` whether or not the file exists
    (the group is optional), so the name counts only where the config tree has the file."""
    if not choice or not (CONF_DIR / "tuning" / f"{choice}.yaml").is_file():
        return None
    return f"tuning/{choice}.yaml"


def task(cfg: DictConfig) -> dict[str, Any]:
    """The body of one Hydra job: :func:`mpq_cli.runner.run` into Hydra's output directory.

    A single run's problem exits with one line (code 2; 130 after an interrupt). A sweep's
    job instead records how it ended in the sweep's ``jobs.jsonl`` and prints its ``[k/N]``
    line, so one job's problem leaves the others running and the sweep's exit code says
    what happened (:mod:`mpq_cli.sweep`)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hc = HydraConfig.get()
    out = Path(hc.runtime.output_dir)
    if hc.mode != RunMode.MULTIRUN:
        try:
            summary = _run_job(cfg, hc, out, _fail)
        except Exception as exc:  # noqa: BLE001 - summary.json says "failed: ..." already
            _fail(_unexpected(exc, out))
        if summary["status"] == "interrupted":
            raise SystemExit(EXIT_INTERRUPTED)
        return summary
    from mpq_cli import resume, sweep

    sweep_dir = Path(str(hc.sweep.dir))
    if sweep.interrupted(sweep_dir):  # the sweep was interrupted before this job began
        _remove_if_empty(out)
        sweep.end(sweep_dir, hc.job.num, sweep.NOT_STARTED, out)
        return {"status": sweep.NOT_STARTED}
    if cfg.logger.progress == "auto":
        # jobs side by side would interleave their bars: each job says one line instead
        OmegaConf.update(cfg, "logger.progress", "off")
    failure: list[str] = []
    record = resume.read_sweep_record(sweep_dir)  # None unless mpq reproduce made the sweep
    if record is not None:
        try:
            kept = _reusable(cfg, out, record)
        except resume.StillRunning as exc:
            failure.append(str(exc))
        else:
            if kept is not None:  # the earlier invocation's run stands: nothing to do
                line = _job_result({**kept, "status": sweep.REUSED}, cfg, out)
                k = sweep.end(sweep_dir, hc.job.num, sweep.REUSED, out, line)
                sys.stderr.write(f"mpq run: {k} {line}\n")
                return kept
    if not failure:
        try:
            summary = _run_job(cfg, hc, out, failure.append)
        except Exception as exc:  # noqa: BLE001 - the run's summary says "failed: ..." already
            failure.append(_unexpected(exc, out, where=False))  # its line names the run dir
    if failure:
        summary = {"status": f"failed: {failure[0]}"}
    status = str(summary["status"])
    if status == "interrupted":
        sweep.interrupt(sweep_dir)
    elif status == sweep.COMPLETE and record is not None:
        with contextlib.suppress(OSError):  # without it, the next invocation runs it again
            resume.write_job_record(out, record)
    line = _job_result(summary, cfg, out)
    k = sweep.end(sweep_dir, hc.job.num, status, out, line)
    sys.stderr.write(f"mpq run: {k} {line}\n")
    return summary


def _reusable(cfg: DictConfig, out: Path, record: Any) -> dict[str, Any] | None:
    """In a sweep of ``mpq reproduce``: the summary of ``out``'s run if it may stand
    (:func:`mpq_cli.resume.finished`), else None, with the earlier run's files removed so
    that the job runs again."""
    from mpq_cli import resume
    from mpq_cli.runner import config_text, resolved_config

    kept = (resume.finished(out, config_text(resolved_config(cfg)), record.fingerprint)
            if record.reuse else None)
    if kept is None:
        resume.clear_run(out)
    return kept


def _unexpected(exc: BaseException, out: Path, where: bool = True) -> str:
    """The one line for a job that failed after it started: the reason, as summary.json
    records it, and (``where``) where the traceback went: appended to the run's
    ``run.log``, the whole story for whoever debugs it."""
    reason = one_line(exc) or type(exc).__name__
    log = out / "run.log"
    try:
        with log.open("a") as f:
            f.write(traceback.format_exc())
    except OSError:
        return reason
    return f"{reason} (traceback in {log})" if where else reason


def _run_job(cfg: DictConfig, hc: Any, out: Path,
             fail: Callable[[str], object]) -> dict[str, Any]:
    """:func:`mpq_cli.runner.run` into ``out``; a problem that ends the run goes to ``fail``
    as one line (a single run exits with it, a sweep's job records it)."""
    from mpq_cli.log import LogWriterError
    from mpq_cli.runner import RunDirError, run

    try:
        labels = {"experiment": hc.runtime.choices.get("experiment"),
                  "tuning": tuning_file(hc.runtime.choices.get("tuning")),
                  "overrides": list(hc.overrides.task)}
        return run(cfg, out, labels)
    except ConfigError as exc:
        # reached only when pre-flight could not see the job (e.g. a custom sweeper)
        _remove_if_empty(out)
        fail(str(exc))
    except RunDirError as exc:
        fail(str(exc))
    except (OSError, LogWriterError) as exc:  # e.g. a full disk: summary.json says so too
        _remove_if_empty(out)  # a directory with nothing of the run's in it
        fail(f"{out}: {_os_reason(exc)}")
    return {"status": "failed"}


def _job_result(summary: dict[str, Any], cfg: DictConfig, out: Path) -> str:
    """``complete: seller x moving seed 3, fraction_of_best=0.92 -> DIR`` for a job's line
    (a failure's reason at the end)."""
    from mpq_cli import registry as R

    status, _, reason = str(summary["status"]).partition(": ")
    line = f"{status}: {cfg.env.name} x {cfg.approx.name} seed {cfg.seed}"
    ev = summary.get("eval")
    key = R.env_spec(str(cfg.env.name)).headline
    if isinstance(ev, dict) and key in ev:
        value = ev[key]
        line += f", {key}={value:.4g}" if isinstance(value, float) else f", {key}={value}"
    line += f" -> {out}"
    return line + (f" ({reason})" if reason else "")


@contextlib.contextmanager
def _hydra_raises() -> Iterator[None]:
    """Hydra re-raises what fails in its own code (HYDRA_FULL_ERROR) instead of printing a
    traceback and exiting 1; the jobs catch their own exceptions (:func:`task`)."""
    import os

    saved = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = saved


def main(argv: Sequence[str]) -> int:
    """``mpq run ARGS``: pre-flight, then hand ``ARGS`` to Hydra as its command line; the
    exit code (2 for a bad config, 130 after an interrupt). A sweep ends with one line
    (:func:`mpq_cli.sweep.Tally.line`): 0 only if every job completed."""
    import hydra

    from mpq_cli import sweep
    from mpq_cli.hydra_hooks import checked_once, mode_known, plugins_scanned_once, values_copied
    from mpq_cli.interrupts import interrupts
    from mpq_cli.resume import may_resume
    from mpq_cli.workers import forked_workers, freeze_start_up, guessed_workers, serve_ahead

    register()
    ahead = guessed_workers(argv)
    if ahead is not None:  # the workers' server starts while pre-flight runs
        serve_ahead(ahead)
    try:
        n_jobs, multirun, dir_key, target, echo, workers, mode = preflight(argv)
    except SystemExit as exc:  # one line on stderr already
        return exc.code if isinstance(exc.code, int) else EXIT_CONFIG
    claim: DirClaim | None = None
    if target is not None:
        try:
            claim = claim_dir(dir_key, target, "mpq run -m" if multirun else "mpq run",
                              multirun)
        except ConfigError as exc:
            sys.stderr.write(f"mpq run: error: {exc}\n")
            return EXIT_CONFIG
        # Hydra writes exactly the directory claimed (its ${now:...} would give another)
        argv = [*argv, f"{dir_key}={_quoted(str(target))}"]
        if multirun and may_resume(target):
            sweep.set_aside(target)  # mpq reproduce again into its sweep: a new record
    sweep.expect(n_jobs if multirun else None)
    freeze_start_up()  # pre-flight's garbage collected, the rest kept out of collections
    app = hydra.main(config_path=str(CONF_DIR), config_name="config",
                     version_base="1.3")(task)
    saved = sys.argv
    sys.argv = ["mpq run", *argv]
    code = 0
    try:
        # a sweep's launching process: an interrupt starts no new job (sweep.on_interrupt)
        stopping = interrupts(sweep.on_interrupt) if multirun else contextlib.nullcontext()
        echoing = sweep.Echo(target) if echo and target is not None else None
        try:
            # Hydra's own writes (.hydra/, multirun.yaml) reach us as exceptions, not as
            # its printed traceback: a full disk there is one line too
            with checked_once(), values_copied(), mode_known(mode), plugins_scanned_once(), \
                    stopping, _hydra_raises(), forked_workers(workers):
                app()
        finally:
            if echoing is not None:
                echoing.stop()
    except SystemExit as exc:  # Hydra's own exit: a job's exception, or a usage error
        code = exc.code if isinstance(exc.code, int) else 1
    except OSError as exc:  # e.g. ENOSPC or EFBIG while Hydra wrote its record
        where = f"{target}: " if target is not None and not exc.filename else ""
        sys.stderr.write(f"mpq run: error: {where}{_os_reason(exc)}\n")
        code = EXIT_CONFIG
    except Exception as exc:  # noqa: BLE001 - what Hydra would print as its short error
        sys.stderr.write(f"mpq run: error: {hydra_message(exc)}\n")
        code = 1
    except KeyboardInterrupt:  # a second interrupt stopped the sweep at once
        code = EXIT_INTERRUPTED
    finally:
        sys.argv = saved
        if claim is not None:
            claim.release()
    sweep_dir = sweep.current()
    if multirun and sweep_dir is not None:
        tally = sweep.tally(sweep_dir, n_jobs)
        sys.stderr.write(tally.line(sweep_dir) + "\n")
        code = code or tally.exit_code
    return code
