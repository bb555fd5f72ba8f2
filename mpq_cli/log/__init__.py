"""A run's MCAP log, ``run.mcap`` (README "Logs"): one module per concern.

- :mod:`~mpq_cli.log.schemas`: the topics, their JSON Schemas, the metadata names
- :mod:`~mpq_cli.log.partition`: ``/approx/partition``, a tree's partition for Foxglove
- :mod:`~mpq_cli.log.snapshot_q`: Q rebuilt from a Moving Prototypes snapshot
- :mod:`~mpq_cli.log.encoding`: what both writers make of what a run logs (message data)
- :mod:`~mpq_cli.log.writer`: :class:`RunLog`, the log written in the run's process
- :mod:`~mpq_cli.log.process_writer`: :class:`ProcessRunLog`, the same file through a helper
- :mod:`~mpq_cli.log.reader`: reading a finished or unfinished file (inspect, the report)
- :mod:`~mpq_cli.log.live`: :class:`LiveView`, the topics served to Foxglove as the run learns
- :mod:`~mpq_cli.log.tee`: :class:`TeeLog`, one writer for several (the file and the live view)
- :mod:`~mpq_cli.log.recover`: ``mpq recover``, a killed run's log as a complete file
- :mod:`~mpq_cli.log.inspect`: ``mpq inspect``

The run lock (``run.lock``, whether a run's process is still there) is not part of the log:
it is :mod:`mpq_cli.runlock`, which the runner holds with logging on or off.
"""

from mpq_cli.log.inspect import format_summary, inspect_main
from mpq_cli.log.live import LiveError, LiveView
from mpq_cli.log.process_writer import LogWriterError, ProcessRunLog
from mpq_cli.log.reader import UNFINISHED_NOTE, is_complete, read_messages, summarise
from mpq_cli.log.recover import (
    RECOVERED,
    NothingToRecover,
    RecoverError,
    recover,
    recover_main,
)
from mpq_cli.log.schemas import (
    SCHEMAS,
    TOPIC_EVAL,
    TOPIC_EXPERIENCE,
    TOPIC_PARTITION,
    TOPIC_SNAPSHOT,
    TOPIC_STATS,
    TREE_STATS,
)
from mpq_cli.log.tee import TeeLog
from mpq_cli.log.writer import RunLog, RunLogWriter

__all__ = [
    "RECOVERED", "SCHEMAS", "TOPIC_EVAL", "TOPIC_EXPERIENCE", "TOPIC_PARTITION",
    "TOPIC_SNAPSHOT", "TOPIC_STATS", "TREE_STATS", "UNFINISHED_NOTE", "LiveError", "LiveView",
    "LogWriterError", "NothingToRecover", "ProcessRunLog", "RecoverError", "RunLog",
    "RunLogWriter", "TeeLog",
    "format_summary", "inspect_main", "is_complete", "read_messages", "recover", "recover_main",
    "summarise",
]
