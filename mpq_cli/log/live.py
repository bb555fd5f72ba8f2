"""``logger.live=true``: the run's topics served over Foxglove's WebSocket protocol while it
learns (README "Watch it learn"), by :class:`LiveView`, a
:class:`~mpq_cli.log.writer.RunLogWriter` the runner writes to beside ``run.mcap`` (or alone,
with ``logger.enabled=false``).

It uses the Foxglove SDK (``pip install 'mpq[live]'``), imported only here and only when a
live view is asked for. Every topic of :data:`~mpq_cli.log.schemas.SCHEMAS` is advertised with
its JSON Schema; a message is made only for a topic some client subscribes to (the SDK's
``Channel.has_sinks``), so an unwatched live view costs the learning loop one check per
experience. Experiences are sent in batches, at least every :data:`SEND_EVERY_S`, with the
log times ``run.mcap`` would give them (``logger.time_source``).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import socket
import time
from collections.abc import Mapping
from typing import Any

from mpq_cli.log.encoding import (
    BATCH,
    LogClock,
    experience_data,
    experience_rows,
    floats,
    indexed,
    message_bytes,
)
from mpq_cli.log.partition import drawn_partition
from mpq_cli.log.schemas import (
    SCHEMAS,
    TOPIC_EVAL,
    TOPIC_EXPERIENCE,
    TOPIC_PARTITION,
    TOPIC_SNAPSHOT,
    TOPIC_STATS,
)

__all__ = ["INSTALL_HINT", "SEND_EVERY_S", "LiveError", "LiveView", "is_loopback"]


INSTALL_HINT = "pip install 'mpq[live]'"
SEND_EVERY_S = 0.2
"""Longest an experience waits before it is sent to a watching client (s)."""


class LiveError(RuntimeError):
    """The live view cannot start; the message is one line naming the setting."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (127.0.0.0/8, ::1 or localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve to any address
        return False


def _url(host: str, port: int) -> str:
    """The address to connect to: a server on every interface (0.0.0.0, ::) is reached by
    this machine's name, which is no address a client can dial itself."""
    if host in ("0.0.0.0", "::", ""):
        host = socket.gethostname()
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"


class LiveView:
    """The run's topics on a Foxglove WebSocket server at ``host:port`` (0: any free port;
    :attr:`address` says which). ``every`` and ``time_source`` as for
    :class:`~mpq_cli.log.writer.RunLog`. Raises :class:`LiveError` if the SDK is missing or
    the server cannot listen there."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, *, every: int = 1,
                 time_source: str = "monotonic") -> None:
        try:
            import foxglove
        except ImportError:
            raise LiveError(f"logger.live: the live view needs the Foxglove SDK: "
                            f"{INSTALL_HINT}") from None
        sdk_log = logging.getLogger("foxglove")
        if sdk_log.level == logging.NOTSET:  # its "Started server", "Shutting down": the run
            sdk_log.setLevel(logging.WARNING)  # logs the address itself
        context = foxglove.Context()  # ours alone: nothing else's channels reach the server
        try:
            self._server = foxglove.start_server(name="mpq", host=host, port=port,
                                                 context=context)
        except RuntimeError as exc:
            why = str(exc).removeprefix("FoxgloveError: ")
            if "in use" in why:
                raise LiveError(f"logger.live_port: {port} is in use on {host}; stop what "
                                f"holds it or choose another (logger.live_port=0: any free "
                                f"port)") from None
            raise LiveError(f"logger.live_host: cannot listen on {host}:{port} ({why})") from None
        self._context = context  # kept: the server sees no channel of a collected context
        self.host = host
        self.port = int(self._server.port)
        self.address = _url(host, self.port)
        self.every = int(every)
        self._channels = {
            topic: foxglove.Channel(topic, schema=foxglove.Schema(
                name=name, encoding="jsonschema", data=json.dumps(schema, sort_keys=True).encode()),
                message_encoding="json", context=context)
            for topic, (name, schema) in SCHEMAS.items()}
        self._experience = self._channels[TOPIC_EXPERIENCE]
        self._log_time = LogClock(time_source)
        self._templates: dict[tuple[int, int, int], str] = {}
        self._pending: list[tuple[Any, ...]] = []
        self._last_send = time.monotonic()
        self._open = True

    @property
    def closed(self) -> bool:
        return not self._open

    def _watched(self, topic: str) -> bool:
        return self._open and self._channels[topic].has_sinks()

    def _publish(self, topic: str, data: bytes, t: int) -> None:
        self._channels[topic].log(data, log_time=t)

    def _send_pending(self) -> None:
        pending, self._pending = self._pending, []
        for t, data in experience_data(pending, self._templates):
            self._experience.log(data, log_time=t)
        self._last_send = time.monotonic()

    def _maybe_send(self) -> None:
        if (len(self._pending) >= BATCH
                or time.monotonic() - self._last_send >= SEND_EVERY_S):
            self._send_pending()

    def experience(self, index: int, episode: int, s: Any, a: Any, r: float, s_next: Any,
                   terminal: bool, delta: float = 0.0, applied: bool = False) -> bool:
        """As :meth:`RunLog.experience`; the numbers are copied only while someone watches."""
        if self.every == 0 or int(index) % self.every != 0:
            return False
        if self._watched(TOPIC_EXPERIENCE):
            self._pending.append((int(index), int(episode), floats(s), floats(a), float(r),
                                  floats(s_next), bool(terminal), float(delta), bool(applied),
                                  self._log_time(index)))
            self._maybe_send()
        return True

    def experiences(self, start: int, episode: Any, s: Any, a: Any, r: Any, s_next: Any,
                    terminal: Any, delta: Any, applied: Any) -> int:
        """As :meth:`RunLog.experiences`; how many ``every`` selects."""
        if self.every == 0:
            return 0
        n = len(r)
        selected = len(range(start + (-start) % self.every, start + n, self.every))
        if selected and self._watched(TOPIC_EXPERIENCE):
            self._pending.extend(experience_rows(start, self.every, episode, s, a, r, s_next,
                                                 terminal, delta, applied, self._log_time.times))
            self._maybe_send()
        return selected

    def _message(self, topic: str, index: int, data: Mapping[str, Any]) -> None:
        if self._watched(topic):
            self._send_pending()  # in the order things happened
            self._publish(topic, message_bytes(indexed(topic, index, data)),
                          self._log_time(index))

    def snapshot(self, index: int, snapshot: Mapping[str, Any]) -> None:
        """The snapshot, and its partition (drawn only while someone watches it)."""
        if not (self._watched(TOPIC_SNAPSHOT) or self._watched(TOPIC_PARTITION)):
            return
        self._send_pending()
        message, t = indexed(TOPIC_SNAPSHOT, index, snapshot), self._log_time(index)
        if self._watched(TOPIC_SNAPSHOT):
            self._publish(TOPIC_SNAPSHOT, message_bytes(message), t)
        if self._watched(TOPIC_PARTITION):
            data = drawn_partition(message, t)
            if data is not None:
                self._publish(TOPIC_PARTITION, data, t)

    def stats(self, index: int, counters: Mapping[str, Any]) -> None:
        self._message(TOPIC_STATS, index, counters)

    def eval(self, index: int, results: Mapping[str, Any]) -> None:
        self._message(TOPIC_EVAL, index, results)

    def flush(self) -> None:
        """Send the experiences waiting."""
        if self._open:
            self._send_pending()

    def close(self) -> None:
        """Send what waits, close the channels and stop the server (idempotent)."""
        if not self._open:
            return
        try:
            self._send_pending()
        finally:
            self._open = False
            for channel in self._channels.values():
                channel.close()
            self._server.stop()

