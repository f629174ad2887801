"""sd_notify against fake NOTIFY_SOCKETs (path and abstract) and the atomic status file."""

import os
import socket
import uuid
from datetime import UTC, datetime

import pytest

from prosumer_daemon.runtime.health import (
    Notifier,
    read_status,
    watchdog_interval_s,
    write_status,
)


@pytest.fixture
def path_socket(tmp_path):
    p = tmp_path / "notify.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(p))
    s.settimeout(2)
    yield str(p), s
    s.close()


@pytest.fixture
def abstract_socket():
    name = f"prosumer-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(b"\0" + name.encode())
    s.settimeout(2)
    yield "@" + name, s
    s.close()


@pytest.mark.parametrize("fixture", ["path_socket", "abstract_socket"])
def test_messages_arrive(fixture, request):
    address, sock = request.getfixturevalue(fixture)
    n = Notifier({"NOTIFY_SOCKET": address})
    assert n.enabled
    assert n.ready() and n.watchdog() and n.status("cycle ok\nlevel mpc") and n.stopping()
    got = [sock.recv(4096).decode() for _ in range(4)]
    assert got == ["READY=1", "WATCHDOG=1", "STATUS=cycle ok level mpc", "STOPPING=1"]


def test_uses_process_environment(path_socket, monkeypatch):
    address, sock = path_socket
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    assert Notifier().ready()
    assert sock.recv(100) == b"READY=1"


def test_noop_without_socket(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier()
    assert not n.enabled
    assert n.ready() is False and n.watchdog() is False and n.status("x") is False


def test_send_failure_is_logged_once_and_never_raises(tmp_path):
    from structlog.testing import capture_logs
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    with capture_logs() as logs:
        assert n.watchdog() is False and n.watchdog() is False
    assert [e["event"] for e in logs] == ["sd_notify_failed"]


def test_watchdog_interval():
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000"}) == 15.0
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "abc"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": "1"}) is None
    env = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}
    assert Notifier(env).watchdog_interval_s() == 1.0


def test_status_file_atomic(tmp_path):
    p = tmp_path / "status.json"
    t = datetime(2021, 11, 1, 12, 15, tzinfo=UTC)
    write_status(p, last_cycle_utc=t, fallback_level="mpc",
                 sources={"historian": True, "plc1": False, "carbon": "stale"})
    doc = read_status(p)
    assert doc == {"last_cycle_utc": "2021-11-01T12:15:00Z", "fallback_level": "mpc",
                   "sources": {"historian": "ok", "plc1": "failed", "carbon": "stale"}}
    write_status(p, last_cycle_utc=None, fallback_level="rules", sources={}, extra={"cycle": 7})
    assert read_status(p)["fallback_level"] == "rules" and read_status(p)["cycle"] == 7
    assert [f.name for f in tmp_path.iterdir()] == ["status.json"]  # no temporary files left
    assert oct(p.stat().st_mode & 0o777) == "0o644"


def test_status_file_failure_leaves_old_file(tmp_path):
    p = tmp_path / "status.json"
    write_status(p, last_cycle_utc=None, fallback_level="mpc", sources={})
    with pytest.raises(TypeError):
        write_status(p, last_cycle_utc=None, fallback_level="mpc", sources={},
                     extra={"bad": object()})
    assert read_status(p)["fallback_level"] == "mpc"
    assert [f.name for f in tmp_path.iterdir()] == ["status.json"]
