"""SIGKILL in the middle of a cycle's write phase, then a restart on the same audit DB
(tests/support/killable_loop.py runs the real Cycle, SqlAuditStore and sim devices)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from tests.support import ROOT

pytestmark = pytest.mark.slow  # two daemon-like processes with the real sim servers

LOOP = ["-m", "tests.support.killable_loop"]  # run with cwd=ROOT, where ``-m`` finds it


def _start(db, indices, slow):
    return subprocess.Popen([sys.executable, *LOOP, str(db), indices, str(slow)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            cwd=ROOT)


def _rows(db):
    with sa.create_engine(f"sqlite:///{db}").connect() as conn:
        return conn.execute(sa.text("select cycle_id, payload from prosumer_audit")).all()


@pytest.fixture(scope="module")
def killed_and_restarted(tmp_path_factory):
    db = tmp_path_factory.mktemp("sigkill") / "audit.sqlite"

    proc = _start(db, "0,1,2,3,4,5", slow=3)
    lines, deadline = [], time.monotonic() + 40
    try:
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.split())
            if line.startswith("HALF"):
                os.kill(proc.pid, signal.SIGKILL)  # mid write batch: PLC written, inverter not
                break
    finally:
        proc.kill()
        proc.wait(10)
    assert lines and lines[-1][0] == "HALF", lines
    completed = [w[1] for w in lines if w[0] == "DONE"]
    killed = lines[-1][1]
    before = _rows(db)
    assert Path(f"{db}.journal.json").exists()  # the note the killed batch left
    # restart: the last completed cycle runs again (idempotent append), then time moves on
    out = subprocess.run([sys.executable, *LOOP, str(db), "2,4,5", "-1"], timeout=40,
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return completed, killed, before, _rows(db), Path(f"{db}.journal.json")


def test_no_duplicate_and_no_lost_audit_rows(killed_and_restarted):
    completed, killed, before, after, _ = killed_and_restarted
    assert completed == ["k-20211115T1200Z", "k-20211115T1215Z", "k-20211115T1230Z"]
    assert sorted(r[0] for r in before) == completed  # every completed cycle was recorded
    ids = [r[0] for r in after]
    assert len(ids) == len(set(ids))  # cycle_id unique, the re-run cycle not duplicated
    assert set(completed) <= set(ids)
    assert {"k-20211115T1300Z", "k-20211115T1315Z"} <= set(ids)
    assert killed not in ids  # the killed cycle never reached its record phase
    first = dict(before)["k-20211115T1230Z"]
    assert dict(after)["k-20211115T1230Z"] == first  # the first record is kept


def test_half_applied_write_batch_is_flagged(killed_and_restarted):
    _, killed, before, after, _ = killed_and_restarted
    rows = {cid: json.loads(p) for cid, p in after}
    flag = rows[f"{killed}-interrupted"]  # recorded by the restarted process's first cycle
    assert flag["fallback_level"] == "interrupted" and flag["interrupted_cycle_id"] == killed
    assert "batch half applied" in flag["reason"], flag["reason"]
    note = flag["journal"]
    assert note["devices"] == ["plc1", "inverters"] and note["written"] == ["plc1"]
    assert note["cycle_id"] == killed and note["t0_utc"] == "2021-11-15T12:45:00Z"
    last_done = max(json.loads(p)["guarded"]["heartbeat"] for _, p in before)
    assert note["values"]["heartbeat"] == last_done + 1  # the killed batch's own values
    assert flag["detected_by"] == "k-20211115T1230Z"  # the restart's first cycle


def test_journal_is_cleared_once_recorded(killed_and_restarted):
    """After the restart every cycle is recorded: no note is left to flag at the next start."""
    *_, after, journal = killed_and_restarted
    assert not any(json.loads(p).get("interrupted_cycle") for cid, p in after
                   if cid in ("k-20211115T1300Z", "k-20211115T1315Z"))
    assert not journal.exists()
