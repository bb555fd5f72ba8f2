"""What the fork server of :mod:`mpq_cli.workers` imports once, so that every process forked
from it (a sweep's worker, a sweep of ``mpq reproduce``) starts with it: Hydra's joblib job
runner, the run's own modules and every compiled kernel loaded
(:func:`mpq_cli._warmup.warm_up`), with Hydra's plugin packages scanned once a process
(:func:`mpq_cli.hydra_hooks.scan_plugins_once`).

A failure here costs only the head start: each worker then imports and loads as a job does,
and meets any real problem there, where the job reports it."""

from __future__ import annotations

import contextlib

with contextlib.suppress(Exception):
    import hydra_plugins.hydra_joblib_launcher._core  # noqa: F401 - the job's own function

    # not mpq_cli.cli: a fork runs its parent's main module again (as multiprocessing does),
    # and runpy warns on stderr when that module (python -m mpq_cli.cli) is imported already
    from mpq_cli import app  # noqa: F401 - the task each job runs
    from mpq_cli._warmup import warm_up
    from mpq_cli.hydra_hooks import scan_plugins_once
    from mpq_cli.workers import freeze_start_up

    scan_plugins_once()  # each job a worker runs sets Hydra's plugins up again: scan once
    warm_up()
    freeze_start_up()  # every fork starts with it frozen
