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
import importlib.resources
import logging
import re
import shutil
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from mpq_cli.config import ConfigError, one_line, register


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
def _hydra_message(exc: BaseException) -> str:
    """One line for a Hydra composition error: the key (or group) first, then what is wrong
    and, for an unknown key or option, what is allowed."""
    from hydra.errors import MissingConfigException

    if isinstance(exc, MissingConfigException):
        m = re.search(r"Could not find '([^']+)/([^'/]+)'", str(exc))
        if m:
            group, name = m.groups()
            options = sorted(o for o in (exc.options or []) if not o.startswith("base_"))
            where = (f"choose one of {', '.join(options)}" if options
                     else f"no {group} options are installed")
            return f"{group}: unknown option {name!r}; {where}"
    cause = exc.__cause__
    if cause is not None and "full_key:" in str(cause):
        msg = one_line(cause)
        obj = getattr(cause, "object_type", None)
        if "not in" in msg and dataclasses.is_dataclass(obj):
            allowed = ", ".join(f.name for f in dataclasses.fields(obj))
            return f"{msg.split(':', 1)[0]}: unknown key; allowed here: {allowed}"
        return msg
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
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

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
    batches = BasicSweeper.split_arguments(combined, None)
    return [list(job) for batch in batches for job in batch]


def preflight(argv: Sequence[str]) -> int:
    """Compose, validate and build every job ``argv`` describes; the number of jobs.
    A problem exits with code 2 and one line on stderr."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.utils import get_args_parser

    from mpq_cli._seed_copies import plain_seed
    from mpq_cli.config import validate
    from mpq_cli.runner import build

    args = get_args_parser().parse_args(list(argv))
    if any(getattr(args, f, False) for f in _INFO_FLAGS):
        return 0
    modes = [flag for flag, on in (("--run", args.run), ("-m/--multirun", args.multirun),
                                   ("--cfg", args.cfg), ("--info", args.info)) if on]
    if len(modes) > 1:
        _fail(f"{' and '.join(modes)} cannot be combined (Hydra runs one mode at a time; "
              f"--cfg shows one job's config: give it a single value per key, without -m)")
    conf = Path(args.config_dir).resolve() if args.config_dir else CONF_DIR
    name = args.config_name or "config"
    seen: set[tuple[str, ...]] = set()
    # what building says (warnings, notes) the run itself says again, in its log
    quiet = logging.getLogger("mpq_cli")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        with initialize_config_dir(config_dir=str(conf), version_base="1.3", job_name="mpq"):
            jobs = _jobs(list(args.overrides), bool(args.multirun), name)
            hydra_cfg = compose(name, overrides=jobs[0], return_hydra_config=True).hydra
            dir_key = "hydra.sweep.dir" if args.multirun else "hydra.run.dir"
            section = hydra_cfg.sweep if args.multirun else hydra_cfg.run
            raw = OmegaConf.to_container(section, resolve=False)
            assert isinstance(raw, dict)
            check_output_dir(dir_key, str(raw["dir"]))
            for job in jobs:
                key = tuple(sorted(o for o in job if not o.startswith("seed=")))
                if key in seen and all(plain_seed(o) for o in job if o.startswith("seed=")):
                    # only a valid seed differs from a job already composed and built: a
                    # composition costs about 80 ms, and most sweeps are over seeds
                    continue
                cfg = compose(name, overrides=job)
                if key in seen:
                    validate(cfg)
                    continue
                seen.add(key)
                build(validate(cfg))
    except ConfigError as exc:
        _fail(str(exc))
    except Exception as exc:  # noqa: BLE001 - Hydra's composition errors, one line each
        _fail(_hydra_message(exc))
    finally:
        quiet.setLevel(level)
    return len(jobs)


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
    if all(p.name in (".hydra", "run.log") or p.name.endswith(".log") for p in out.iterdir()):
        shutil.rmtree(out, ignore_errors=True)


def tuning_file(choice: str | None) -> str | None:
    """The per-problem settings file a job composed, as ``tuning/<env>_<approx>.yaml``, or
    None. Hydra names the ``tuning`` option ``<env>_<approx>`` whether or not the file exists
    (the group is optional), so the name counts only where the config tree has the file."""
    if not choice or not (CONF_DIR / "tuning" / f"{choice}.yaml").is_file():
        return None
    return f"tuning/{choice}.yaml"


def task(cfg: DictConfig) -> dict[str, Any]:
    """The body of one Hydra job: :func:`mpq_cli.runner.run` into Hydra's output directory."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from mpq_cli.mcaplog_process import LogWriterError
    from mpq_cli.runner import RunDirError, run

    hc = HydraConfig.get()
    out = Path(hc.runtime.output_dir)
    try:
        labels = {"experiment": hc.runtime.choices.get("experiment"),
                  "tuning": tuning_file(hc.runtime.choices.get("tuning")),
                  "overrides": list(hc.overrides.task)}
        summary = run(cfg, out, labels)
    except ConfigError as exc:
        # reached only when pre-flight could not see the job (e.g. a custom sweeper)
        _remove_if_empty(out)
        _fail(str(exc))
    except RunDirError as exc:
        _fail(str(exc))
    except (OSError, LogWriterError) as exc:  # e.g. a full disk: summary.json says so too
        _remove_if_empty(out)  # a directory with nothing of the run's in it
        _fail(f"{out}: {_os_reason(exc)}")
    if summary["status"] == "interrupted" and hc.mode == RunMode.RUN:
        raise SystemExit(EXIT_INTERRUPTED)
    return summary


def main(argv: Sequence[str]) -> int:
    """``mpq run ARGS``: pre-flight, then hand ``ARGS`` to Hydra as its command line."""
    import hydra

    register()
    preflight(argv)
    app = hydra.main(config_path=str(CONF_DIR), config_name="config",
                     version_base="1.3")(task)
    saved = sys.argv
    sys.argv = ["mpq run", *argv]
    try:
        with _checked_once(), _seeds_copied():
            app()
    finally:
        sys.argv = saved
    return 0


@contextlib.contextmanager
def _checked_once() -> Iterator[None]:
    """Hydra's sweeper without its own check of a sweep's jobs. Before it launches a batch,
    Hydra composes every job of it once more to catch composition errors, one after the
    other while no job runs (``Sweeper.validate_batch_is_legal``: 16.7 s of ``capacity``'s
    51 s, 160 jobs). Pre-flight has composed and validated each distinct job already (a
    job that differs only by its seed has its seed checked), so the run skips that."""
    from hydra.plugins.sweeper import Sweeper

    check = Sweeper.__dict__.get("validate_batch_is_legal")
    if check is None:  # another Hydra: leave it as it is
        yield
        return
    Sweeper.validate_batch_is_legal = lambda self, batch: None  # type: ignore[method-assign]
    try:
        yield
    finally:
        Sweeper.validate_batch_is_legal = check  # type: ignore[method-assign]


@contextlib.contextmanager
def _seeds_copied() -> Iterator[None]:
    """Hydra's sweeps with each job that differs from an earlier one only by its seed
    copied, not composed again (:class:`mpq_cli._seed_copies.SeedCopyingLoader`). The
    loader goes to the launcher's workers with each job (pickled by reference to its
    module), so the copies are made there too."""
    from hydra._internal import hydra as hydra_module

    from mpq_cli._seed_copies import SeedCopyingLoader

    loader = getattr(hydra_module, "ConfigLoaderImpl", None)
    if loader is None or not issubclass(SeedCopyingLoader, loader):  # another Hydra
        yield
        return
    hydra_module.ConfigLoaderImpl = SeedCopyingLoader  # type: ignore[misc]
    try:
        yield
    finally:
        hydra_module.ConfigLoaderImpl = loader  # type: ignore[misc]
