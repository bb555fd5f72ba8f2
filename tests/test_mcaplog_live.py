"""``logger.live=true`` (mpq_cli/log/live.py): a run serves its topics over Foxglove's
WebSocket protocol, on this machine only unless told otherwise; a taken port or a missing
SDK is one line; live off imports nothing of it. Every wait has a timeout."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import mpq_commands
import pytest

from mpq_cli.log import SCHEMAS, TOPIC_PARTITION

pytest.importorskip("foxglove", reason="the live view needs pip install 'mpq[live]'")
websockets = pytest.importorskip("websockets")

ROOT = Path(__file__).resolve().parents[1]
ADDRESS = re.compile(r"live view: .*(ws://127\.0\.0\.1:(\d+))")


def _mpq(*args: str) -> list[str]:
    return [sys.executable, "-m", "mpq_cli", *args]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


class _Lines:
    """A process's stderr read on a thread, so that waiting for a line can time out."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stderr:
            with self._new:
                self.lines.append(line)
                self._new.notify_all()

    def wait_for(self, pattern: re.Pattern, timeout: float) -> re.Match:
        with self._new:
            ok = self._new.wait_for(lambda: any(pattern.search(ln) for ln in self.lines),
                                    timeout)
            assert ok, "".join(self.lines)[-3000:]
            return next(m for ln in self.lines if (m := pattern.search(ln)))


async def _watch(url: str, timeout: float) -> tuple[dict, dict]:
    """Connect as Foxglove does, take the advertised channels, subscribe to the partition
    and return the advertisement and the first partition message."""
    async with asyncio.timeout(timeout):
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1",
                                                         "foxglove.websocket.v1"],
                                      max_size=None) as ws:
            channels: dict[str, dict] = {}
            while set(channels) != set(SCHEMAS):
                op = json.loads(await ws.recv())
                if op["op"] == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": channels[TOPIC_PARTITION]["id"]}]}))
            while True:
                frame = await ws.recv()
                if isinstance(frame, bytes) and frame[0] == 1:  # message data
                    sub, _log_time = struct.unpack_from("<IQ", frame, 1)
                    assert sub == 1
                    return channels, json.loads(frame[13:])


@pytest.mark.parametrize("enabled", ["true", "false"])  # beside run.mcap, or alone
def test_a_live_run_serves_its_topics_and_stops_on_sigint(tmp_path, enabled):
    proc = subprocess.Popen(
        _mpq("run", "env=seller", "approx=moving", "agent.experiences=100000000",
             "logger.snapshot_every=2000", "logger.live=true", "logger.live_port=0",
             f"logger.enabled={enabled}",
             "logger.progress=off", f"hydra.run.dir={tmp_path / 'r'}"),
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=_env(),
        start_new_session=True)
    try:
        lines = _Lines(proc)
        url = lines.wait_for(ADDRESS, 120).group(1)
        channels, update = asyncio.run(_watch(url, 60))
        for topic, (name, schema) in SCHEMAS.items():
            assert channels[topic]["schemaName"] == name
            assert channels[topic]["schemaEncoding"] == "jsonschema"
            assert json.loads(channels[topic]["schema"]) == schema
        partition = SCHEMAS[TOPIC_PARTITION][1]
        jsonschema.validators.validator_for(partition)(partition).validate(update)
        assert update["entities"][0]["frame_id"] == "mpq"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 130
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert (tmp_path / "r" / "run.mcap").exists() == (enabled == "true")


def _listening_addresses(port: int) -> set[str]:
    """The local addresses of the sockets listening on ``port`` (Linux's /proc/net)."""
    found = set()
    for name in ("tcp", "tcp6"):
        table = Path("/proc/net") / name
        if not table.exists():
            continue
        for row in table.read_text().splitlines()[1:]:
            local, state = row.split()[1], row.split()[3]
            address, _, hexport = local.partition(":")
            if state == "0A" and int(hexport, 16) == port:  # 0A: LISTEN
                found.add(address)
    return found


def test_the_live_view_listens_on_loopback_only_by_default():
    """Checked on the listening socket itself (no traffic to another address): it is bound
    to 127.0.0.1, so no other interface of the machine reaches it."""
    if not Path("/proc/net/tcp").exists():
        pytest.skip("no /proc/net/tcp to read the listening sockets from")
    from mpq_cli.config import LoggerConfig
    from mpq_cli.log import LiveView

    lg = LoggerConfig(live=True, live_port=0)
    view = LiveView(lg.live_host, lg.live_port)
    try:
        assert _listening_addresses(view.port) == {"0100007F"}  # 127.0.0.1, little-endian
        with socket.create_connection(("127.0.0.1", view.port), timeout=5):
            pass
    finally:
        view.close()
    # stopped with the run (the SDK's server thread lets go of the socket soon after stop)
    deadline = time.monotonic() + 10
    while _listening_addresses(view.port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _listening_addresses(view.port) == set()


def test_a_taken_port_is_one_line_naming_the_setting(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = mpq_commands.mpq("run", "env=seller", "approx=moving", "logger.live=true",
                                f"logger.live_port={port}", f"hydra.run.dir={tmp_path / 'r'}",
                                env=_env())
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"mpq run: error: logger.live_port: {port} is in use on 127.0.0.1; stop what holds "
        f"it or choose another (logger.live_port=0: any free port)"]
    assert not (tmp_path / "r").exists()  # nothing written


def test_a_bad_host_is_one_line_without_the_warning_for_another_host(tmp_path):
    proc = mpq_commands.mpq("run", "env=seller", "approx=moving", "logger.live=true",
                            "logger.live_host=no-such-host.invalid",
                            f"hydra.run.dir={tmp_path / 'r'}", env=_env())
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    # the warning that it listens beyond this machine is for a view that listens
    assert "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    assert lines[0].startswith("mpq run: error: logger.live_host: cannot listen on "
                               "no-such-host.invalid:8765")


def test_every_interface_warns_and_is_reached_by_this_machines_name(tmp_path):
    import socket

    proc = mpq_commands.mpq("run", "env=seller", "approx=table", "agent.experiences=200",
                            "logger.live=true", "logger.live_host=0.0.0.0",
                            "logger.live_port=0", "logger=off",
                            f"hydra.run.dir={tmp_path / 'r'}", env=_env())
    assert proc.returncode == 0, proc.stderr
    assert "logger.live_host=0.0.0.0: the live view listens beyond this machine" in proc.stderr
    assert f"Foxglove WebSocket > ws://{socket.gethostname()}:" in proc.stderr, proc.stderr


_PROBE = """
import sys
if sys.argv[1] == "missing":
    sys.modules["foxglove"] = None  # as if mpq[live] were not installed
from mpq_cli.cli import main
code = main(sys.argv[2:])
print("foxglove" in sys.modules and sys.modules["foxglove"] is not None, code)
"""


def test_live_off_imports_no_foxglove_and_a_missing_sdk_says_what_to_install(tmp_path):
    base = ["run", "env=seller", "approx=moving", "agent.experiences=200",
            "logger.progress=off"]
    off = subprocess.run([sys.executable, "-c", _PROBE, "present", *base,
                          f"hydra.run.dir={tmp_path / 'off'}"], capture_output=True,
                         text=True, env=_env(), timeout=120)
    assert off.stdout.split() == ["False", "0"], off.stderr[-2000:]
    missing = subprocess.run([sys.executable, "-c", _PROBE, "missing", *base,
                              "logger.live=true", f"hydra.run.dir={tmp_path / 'on'}"],
                             capture_output=True, text=True, env=_env(), timeout=120)
    assert missing.stdout.split() == ["False", "2"], missing.stderr[-2000:]
    assert missing.stderr.strip().splitlines() == [
        "mpq run: error: logger.live: the live view needs the Foxglove SDK: "
        "pip install 'mpq[live]'"]
