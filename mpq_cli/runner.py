"""One ``mpq run``: build the environment, domain and approximator a config names, feed the
protocol's experiences, log them to ``run.mcap`` and write ``summary.json``.

:func:`run` is the plain function behind the ``@hydra.main`` entry point (``mpq_cli.app``);
tests compose a config and call it with a directory of their own.

A run directory holds ``config.yaml`` (the resolved config), ``run.mcap``, ``summary.json``
and ``run.log``. ``summary.json`` is written with status ``"running"`` before the first
experience and replaced (atomically) at the end with ``"complete"``, ``"interrupted"``
(SIGINT or SIGTERM: the file is finished cleanly) or ``"failed: <why>"``; a run killed
outright keeps ``"running"`` and an MCAP file without its summary section. While it runs,
the run holds ``run.lock`` (:mod:`mpq_cli.runlock`), so that readers can tell a killed run
from a running one; ``mpq recover`` makes a killed run's log a complete MCAP file.
"""

from __future__ import annotations

import json
import logging
import logging.handlers
import os
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
from omegaconf import DictConfig, OmegaConf

from mpq_cli import __version__
from mpq_cli import registry as R
from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator, Block, Update
from mpq_cli.config import ConfigError, LoggerConfig, Settings, keyed, shows_progress, validate
from mpq_cli.domain import Domain
from mpq_cli.interrupts import interrupts
from mpq_cli.protocols.base import Outcome, ProtocolConfig
from mpq_cli.runlock import LockHeld, RunLock

if TYPE_CHECKING:
    from mpq_cli.log import RunLogWriter

__all__ = ["Interrupted", "RunDirError", "build", "config_text", "resolved_config", "run"]

log = logging.getLogger(__name__)

# Longest block of experiences a protocol hands over at once (RunRecorder.block_end): the
# interrupt check and the progress bar see the run at least this often.
_BLOCK = 1024

SUMMARY = "summary.json"
CONFIG = "config.yaml"
MCAP = "run.mcap"
LOG = "run.log"

class Interrupted(Exception):
    """Raised inside the protocol loop after SIGINT or SIGTERM."""


class RunDirError(RuntimeError):
    """The run directory already holds a run (runs are never overwritten)."""


class _RunLogHandler(logging.FileHandler):
    """``run.log``: a write that fails (a full disk) is dropped, not reported with a
    traceback on stderr; the run's own files report the failure."""

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 - logging's name
        pass


# ------------------------------------------------------------------------------ building
@dataclass
class Built:
    """What a validated config builds."""

    env: gymnasium.Env
    domain: Domain
    approx: Approximator
    protocol: ProtocolConfig
    """The protocol's config with the agent's budget applied."""
    budget: int
    """The most learning experiences the protocol will feed."""


def _plain(obj: Any, config: type) -> Any:
    """A component's own config from its schema object (which adds the option's name)."""
    return config(**{f.name: getattr(obj, f.name) for f in fields(config)})


def build(s: Settings) -> Built:
    """Environment, domain, approximator and protocol settings for ``s``, from the
    components the registry holds under ``s``'s names; a value that only fails here (a
    capacity below 2**d, an unknown gymnasium id, ...) is a ConfigError."""
    env_spec, approx_spec = R.env_spec(s.env_name), R.approx_spec(s.approx_name)
    given = _given_budget(s)
    if s.agent.gamma >= 1 and env_spec.terminates is False:
        # no episode ends, so the undiscounted return of every policy is unbounded: Q has
        # no fixed point and grows with every update (docs/decisions.md)
        raise ConfigError(f"agent.gamma: must be < 1 for env={s.env_name}, a continuing task "
                          f"(no terminal state, so undiscounted values grow without bound), "
                          f"got {s.agent.gamma:g}")
    env_config = _plain(s.env, env_spec.config)
    try:
        env, domain = env_spec.make(env_config)
    except (ValueError, TypeError) as exc:
        raise keyed("env", exc, type(env_config)) from None
    try:
        approx = approx_spec.make(domain, s.approx, s.agent.alpha, s.agent.gamma)
    except (ValueError, TypeError) as exc:
        raise keyed("approx", exc, type(s.approx)) from None
    proto = _plain(s.protocol, env_spec.protocol)
    own = proto.experiences  # the protocol's default budget (not a key of the config)
    if env_spec.prepare is not None:
        try:
            proto = env_spec.prepare(proto, env_config, env, approx)
        except ValueError as exc:
            raise keyed("protocol", exc, type(proto)) from None
    if given is not None:
        key, budget = given
        if proto.experiences != own and proto.experiences != budget:
            # the protocol's own settings chose a budget (the pendulum's thesis counts)
            log.info("budget: %s experiences (%s), not the %s that protocol=%s's settings "
                     "give", f"{budget:,}", key, f"{proto.experiences:,}", s.env_name)
        proto = proto.with_experiences(budget)
    if approx_spec.prepare is not None:
        try:
            proto = approx_spec.prepare(proto, approx, given[0] if given else None)
        except ValueError as exc:
            raise keyed("approx", exc, type(s.approx)) from None
    return Built(env, domain, approx, proto, int(proto.experiences))


def _given_budget(s: Settings) -> tuple[str, int] | None:
    """The budget the config gives, as ``("agent.experiences", experiences)``, or None when
    it leaves the protocol's own (the protocol config's ``experiences`` default)."""
    if s.agent.experiences is None:
        return None
    return "agent.experiences", int(s.agent.experiences)


# ------------------------------------------------------------------------------ recording
class RunRecorder:
    """The protocols' Recorder for a run: MCAP log, tuples high-water mark, progress bar and
    the interrupt check (one flag read per experience)."""

    def __init__(self, approx: Approximator, settings: Settings, runlog: RunLogWriter | None,
                 explorer: Explorer, progress: Any | None) -> None:
        self.approx = approx
        self.log = runlog
        self.lg = settings.logger
        self.explorer = explorer
        self.progress = progress
        self.tuples_max = int(approx.tuples)
        self.last_eval: dict[str, Any] | None = None
        self.interrupted = False
        self.experiences = 0
        self.headline = R.env_spec(settings.env_name).headline
        self._shown = 0

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        if self.interrupted:
            raise Interrupted
        self.experiences = index + 1
        t = self.approx.tuples
        if t > self.tuples_max:
            self.tuples_max = t
        lg, runlog = self.lg, self.log
        if runlog is not None:
            runlog.experience(index, episode, s, a, r, s_next, terminal, update[0], update[1])
            if lg.stats_every and self.experiences % lg.stats_every == 0:
                runlog.stats(index, self.approx.stats())
            if lg.snapshot_every and self.experiences % lg.snapshot_every == 0:
                runlog.snapshot(index, self.approx.snapshot())
        if self.progress is not None and self.experiences - self._shown >= 256:
            self._show()

    def block_end(self, start: int, stop: int) -> int:
        # a block is short enough for a responsive interrupt and progress bar, and stops
        # where counters or a snapshot are due, as experience() would log them
        end = min(stop, start + _BLOCK)
        if self.log is not None:
            for every in (self.lg.stats_every, self.lg.snapshot_every):
                if every:
                    end = min(end, (start // every + 1) * every)
        return end

    def experience_block(self, start: int, episode: int | np.ndarray, s: np.ndarray,
                         a: np.ndarray, r: np.ndarray, s_next: np.ndarray,
                         terminal: np.ndarray, block: Block) -> None:
        n = len(r)
        end = start + n
        if self.block_end(start, end) != end:
            raise ValueError(f"a block of experiences {start}..{end - 1} runs past where the "
                             f"recorder must see the approximator ({self.block_end(start, end)})")
        if n == 0:
            return
        self.experiences = end
        self.tuples_max = max(self.tuples_max, int(block.tuples.max()))
        lg, runlog = self.lg, self.log
        if runlog is not None:
            runlog.experiences(start, episode, s, a, r, s_next, terminal, block.delta,
                               block.applied)
            if lg.stats_every and end % lg.stats_every == 0:
                runlog.stats(end - 1, self.approx.stats())
            if lg.snapshot_every and end % lg.snapshot_every == 0:
                runlog.snapshot(end - 1, self.approx.snapshot())
        if self.progress is not None and self.experiences - self._shown >= 256:
            self._show()
        if self.interrupted:  # after recording: the block is learned, so it is logged too
            raise Interrupted

    def evaluating(self, index: int) -> None:
        if self.log is not None:
            self.log.flush()  # an evaluation can be long: what came before is on disk now
        if self.progress is not None:
            self._show("evaluating")

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        self.tuples_max = max(self.tuples_max, int(self.approx.tuples),
                              int(self.approx.tuples_peak))
        self.last_eval = {k: v for k, v in results.items() if k != "index"}
        if self.log is not None:
            self.log.stats(index, self.approx.stats())
            self.log.snapshot(index, self.approx.snapshot())
            self.log.eval(index, results)
        log.info("evaluation after %d experiences: %s", index,
                 _headline(results, self.headline))
        if self.progress is not None:
            self._show()

    def _show(self, state: str = "") -> None:
        bar = self.progress
        if bar is None:
            return
        bar.update(self.experiences - self._shown)
        self._shown = self.experiences
        # what a budget caps (prototypes, not prototypes + the experience in hand)
        post = {"eps": f"{self.explorer.epsilon(self.experiences):.3g}",
                self.approx.held.split()[0]: self.approx.held_count(int(self.approx.tuples))}
        if self.last_eval is not None:
            post["eval"] = _headline(self.last_eval, self.headline)
        if state:
            post["now"] = state
        bar.set_postfix(post, refresh=False)


def _headline(results: dict[str, Any], key: str) -> str:
    """``key=value`` of the env's headline result, if the results hold it."""
    if key not in results:
        return ""
    v = results[key]
    return f"{key}={v:.4g}" if isinstance(v, float) else f"{key}={v}"


# ------------------------------------------------------------------------------ the run
def _atomic_text(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all: a full disk leaves the previous version (or no
    file), never half of a new one."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _atomic_json(path: Path, data: dict[str, Any]) -> None:
    _atomic_text(path, json.dumps(data, indent=2, allow_nan=False, default=_jsonable) + "\n")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def _finite(obj: Any) -> Any:
    """NaN and infinity as null (JSON has neither)."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _open_log(path: Path, lg: LoggerConfig, resolved: dict[str, Any]) -> RunLogWriter:
    """The run's MCAP log, written by a helper process where ``logger.writer`` says so
    (``auto``: where the run has a core to spare, :func:`~mpq_cli.workers.spare_core`) and
    one can be started here (a daemonic worker may not have children), else inline."""
    from mpq_cli.log import RunLog
    from mpq_cli.workers import spare_core

    kw: dict[str, Any] = dict(every=lg.every, compression=lg.compression,
                              chunk_size=lg.chunk_size, time_source=lg.time_source,
                              flush_interval_s=lg.flush_interval_s, config=resolved)
    if lg.writer == "process" or (lg.writer == "auto" and spare_core()):
        from mpq_cli.log import ProcessRunLog

        try:
            return ProcessRunLog(path, **kw)
        except (AssertionError, OSError) as exc:
            log.warning("writing run.mcap in this process (no helper process: %s)", exc)
    return RunLog(path, **kw)


def _start_live(lg: LoggerConfig) -> RunLogWriter | None:
    """The live view ``logger.live`` asks for, serving already; None when it is off (then
    nothing of it is imported). Its problems are one-line ConfigErrors naming the setting."""
    if not lg.live:
        return None
    from mpq_cli.log.live import LiveError, LiveView, is_loopback

    try:
        view = LiveView(lg.live_host, lg.live_port, every=lg.every, time_source=lg.time_source)
    except LiveError as exc:
        raise ConfigError(str(exc)) from None
    if not is_loopback(lg.live_host):  # said once it listens: a host it cannot use fails
        log.warning("logger.live_host=%s: the live view listens beyond this machine; anyone "
                    "who can reach it on that network can watch the run", lg.live_host)
    log.info("live view: in Foxglove, Open connection > Foxglove WebSocket > %s", view.address)
    return view


def _progress_bar(mode: str, total: int, desc: str) -> Any | None:
    if not shows_progress(mode):
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="exp", dynamic_ncols=True, leave=True)


def _run_protocol(s: Settings, b: Built, rng: np.random.Generator, explorer: Explorer,
                  rec: RunRecorder) -> Outcome:
    return R.env_spec(s.env_name).run(b.approx, b.env, b.protocol, rng, explorer, rec)


def resolved_config(cfg: DictConfig) -> dict[str, Any]:
    """The run's config as plain data, interpolations resolved, Hydra's own node left out:
    what ``config.yaml`` holds."""
    container = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(container, dict)
    return {str(k): v for k, v in container.items() if k != "hydra"}


def config_text(resolved: dict[str, Any]) -> str:
    """``config.yaml``'s text for a :func:`resolved_config`."""
    return OmegaConf.to_yaml(OmegaConf.create(resolved))


def run(cfg: DictConfig, out_dir: str | os.PathLike[str],
        labels: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the experiment ``cfg`` describes into ``out_dir`` and return its summary.

    ``labels`` go into ``summary.json`` as they are (the app adds ``experiment``, the chosen
    experiment file or null, and ``overrides``, the command line's overrides).

    Raises :class:`ConfigError` (before anything is written) for a config the run cannot
    start with and :class:`RunDirError` if ``out_dir`` already holds a run."""
    root = logging.getLogger("mpq_cli")
    if root.level == logging.NOTSET or root.level > logging.INFO:
        root.setLevel(logging.INFO)
    # what building says (a budget in whole batches, ...) is said before run.log may be
    # made: keep it for run.log too
    early = logging.handlers.MemoryHandler(capacity=1 << 20, flushLevel=logging.CRITICAL + 1)
    root.addHandler(early)
    try:
        settings = validate(cfg)
        built = build(settings)
        live = _start_live(settings.logger)  # a taken port stops the run before any file
    finally:
        root.removeHandler(early)
    try:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for name in (SUMMARY, MCAP):
            if (out / name).exists():
                raise RunDirError(f"{out / name}: the directory already holds a run; runs are "
                                  f"never overwritten")
        try:
            lock = RunLock(out)  # held until summary.json says how the run ended
        except LockHeld as exc:
            raise RunDirError(f"{exc}; runs are never overwritten") from None
        try:
            resolved = resolved_config(cfg)
            _atomic_text(out / CONFIG, config_text(resolved))

            handler = _RunLogHandler(out / LOG)
            handler.setFormatter(logging.Formatter(
                "%(asctime)s %(levelname)s %(name)s: %(message)s"))
            early.setTarget(handler)
            early.close()  # hands the kept records to run.log
            root.addHandler(handler)
            try:
                return _execute(settings, built, resolved, out, labels or {}, live)
            finally:
                root.removeHandler(handler)
                handler.close()
        finally:
            lock.release()
    finally:
        if live is not None:
            live.close()  # idempotent: the run has closed it with its log


def _execute(s: Settings, b: Built, resolved: dict[str, Any], out: Path,
             labels: dict[str, Any], live: RunLogWriter | None = None) -> dict[str, Any]:
    summary: dict[str, Any] = {
        "env": s.env_name, "approx": s.approx_name, "seed": s.seed, "experiences": 0,
        "tuples_max": int(b.approx.tuples), "wall_time_s": 0.0, "status": "running",
        "eval": None, "experiment": None, **labels, "mpq_version": __version__,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    _atomic_json(out / SUMMARY, summary)
    log.info("run %s x %s, seed %d, budget %d experiences -> %s", s.env_name, s.approx_name,
             s.seed, b.budget, out)

    rng = np.random.default_rng(s.seed)
    explorer = Explorer(s.agent.exploration, np.random.default_rng([s.seed, 1]))
    lg = s.logger
    runlog: RunLogWriter | None = None
    if lg.enabled:
        runlog = _open_log(out / MCAP, lg, resolved)
    if live is not None:
        from mpq_cli.log import TeeLog

        runlog = live if runlog is None else TeeLog([runlog, live])
    bar = _progress_bar(lg.progress, b.budget, f"{s.env_name}/{s.approx_name} seed {s.seed}")
    rec = RunRecorder(b.approx, s, runlog, explorer, bar)

    def stop() -> None:
        rec.interrupted = True

    t0 = time.perf_counter()
    outcome: Outcome | None = None
    status = "complete"
    try:
        with interrupts(stop):
            outcome = _run_protocol(s, b, rng, explorer, rec)
    except Interrupted:
        status = "interrupted"
        log.warning("interrupted after %d experiences", rec.experiences)
    except BaseException as exc:  # record why, finish the files, then let it propagate
        summary.update(status=f"failed: {' '.join(str(exc).split()) or type(exc).__name__}",
                       experiences=rec.experiences, tuples_max=rec.tuples_max,
                       wall_time_s=time.perf_counter() - t0, eval=rec.last_eval)
        _close(runlog, bar)
        _atomic_json(out / SUMMARY, _finite(summary))
        raise
    wall = time.perf_counter() - t0

    ev: dict[str, Any] | None
    if outcome is not None:
        experiences, ev, history = outcome.experiences, outcome.eval, outcome.history
        trajectories = outcome.trajectories
    else:
        experiences, ev, history, trajectories = rec.experiences, rec.last_eval, [], {}
    if runlog is not None:
        stats = b.approx.stats()
        runlog.stats(experiences, stats)
        runlog.snapshot(experiences, b.approx.snapshot())
        if trajectories:
            runlog.eval(experiences, {"final": True, "trajectories": trajectories})
    _close(runlog, bar)
    summary.update(
        experiences=int(experiences),
        tuples_max=max(rec.tuples_max, int(b.approx.tuples),
                       int(b.approx.tuples_peak)),
        tuples_final=int(b.approx.tuples), wall_time_s=wall, status=status, eval=ev,
        history=[{k: v for k, v in h.items() if k not in ("speeds", "steps", "returns")}
                 for h in history],
        stats=b.approx.stats(), finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    # the most numbers the learner's statistics held at once, where it counts them (Moving
    # Prototypes: docs/decisions.md D69), beside tuples_max
    summary["statistics_max"] = summary["stats"].get("statistics_max")
    _atomic_json(out / SUMMARY, _finite(summary))
    # an interrupted run may have no evaluation yet: then the line ends at what it held
    parts = [f"{experiences} experiences", f"at most {b.approx.tuples_text(summary['tuples_max'])}",
             _headline(ev or {}, R.env_spec(s.env_name).headline)]
    log.info("%s in %.2f s: %s", status, wall, ", ".join(p for p in parts if p))
    return summary


def _close(runlog: RunLogWriter | None, bar: Any | None) -> None:
    if bar is not None:
        bar.close()
    if runlog is not None:
        runlog.close()
