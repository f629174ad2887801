"""The write journal: FileWriteJournal (atomic note on disk) and the Cycle's use of it — a batch
a killed process left is recorded by the next process, a failing journal never stops a write."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from structlog.testing import capture_logs

from adapters.journal import FileWriteJournal
from prosumer_daemon.errors import StorageError
from tests.support import cycle as cycle_kit
from tests.support.cycle import STEP, T0, make, run

site = cycle_kit.site  # the module-scoped fixture, reused


def _events(logs, name):
    return [e for e in logs if e["event"] == name]


# --- FileWriteJournal ---------------------------------------------------------------------------


def test_note_round_trip_and_end(tmp_path):
    j = FileWriteJournal(tmp_path / "state" / "journal.json")
    assert j.interrupted() is None
    j.begin("s-20211115T1200Z", T0, ["plc1", "inverters"], {"heartbeat": 7, "dhw_on": True})
    j.written("plc1")
    note = FileWriteJournal(j.path).interrupted()  # what a new process finds
    assert note == {"cycle_id": "s-20211115T1200Z", "t0_utc": "2021-11-15T12:00:00Z",
                    "devices": ["plc1", "inverters"], "written": ["plc1"],
                    "values": {"heartbeat": 7, "dhw_on": True}}
    j.end()
    assert j.interrupted() is None and not j.path.exists()
    j.end()  # idempotent


def test_torn_or_foreign_file_is_reported_not_raised(tmp_path):
    j = FileWriteJournal(tmp_path / "journal.json")
    j.path.write_bytes(b'{"cycle_id": "s-2021')  # torn (cannot happen with rename, still safe)
    assert "not JSON" in j.interrupted()["error"]
    j.path.write_text('["x"]')
    assert "no cycle_id" in j.interrupted()["error"]
    # a leftover temporary sibling from a kill during _save is ignored
    j.path.unlink()
    (tmp_path / ".journal.json.k3x.tmp").write_text("garbage")
    assert j.interrupted() is None


def test_unwritable_journal_raises_storage_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    j = FileWriteJournal(blocker / "journal.json")  # its folder is a file
    with pytest.raises(StorageError, match="cannot write the write journal"):
        j.begin("c", T0, ["plc1"], {})
    with pytest.raises(StorageError, match="before begin"):
        FileWriteJournal(tmp_path / "j.json").written("plc1")


@settings(max_examples=30, deadline=None)
@given(st.lists(st.sampled_from(["plc1", "inverters", "ev"]), max_size=4),
       st.dictionaries(st.sampled_from(["heartbeat", "p_bat_kw", "dhw_on"]),
                       st.one_of(st.integers(0, 2**32), st.floats(allow_nan=False,
                                                                   allow_infinity=False),
                                 st.booleans())))
def test_a_new_process_reads_exactly_what_was_noted(tmp_path_factory, written, values):
    path = tmp_path_factory.mktemp("j") / "journal.json"
    j = FileWriteJournal(path)
    j.begin("c-1", datetime(2021, 3, 28, 1, 45, tzinfo=UTC), ["plc1", "inverters", "ev"], values)
    for d in written:
        j.written(d)
    note = FileWriteJournal(path).interrupted()
    assert note["written"] == written and note["values"] == values
    assert note["t0_utc"] == "2021-03-28T01:45:00Z"


# --- the Cycle with a journal -------------------------------------------------------------------


def test_clean_cycles_leave_no_note(site, tmp_path):
    cycle, _, plc, inv, audit, _ = make(site)
    cycle.journal = FileWriteJournal(tmp_path / "j.json")
    for k in range(2):
        res = run(cycle, T0 + k * STEP)
        assert res.writes_ok and res.interrupted is None
        assert not cycle.journal.path.exists()
    assert [r.payload["interrupted_cycle"] for r in audit.records] == [None, None]


def test_half_applied_batch_is_recorded_by_the_next_process(site, tmp_path):
    left = FileWriteJournal(tmp_path / "j.json")
    left.begin("t-20211115T1145Z", T0 - STEP, ["plc", "inv"], {"heartbeat": 41})
    left.written("plc")  # killed here: the PLC holds the batch, the inverter the one before
    cycle, _, plc, inv, audit, _ = make(site)
    cycle.journal = FileWriteJournal(left.path)
    with capture_logs() as logs:
        res = run(cycle, T0)
        run(cycle, T0 + STEP)
    assert [r.cycle_id for r in audit.records] == [
        "t-20211115T1145Z-interrupted", "t-20211115T1200Z", "t-20211115T1215Z"]
    flag = audit.records[0]
    assert flag.t_utc == T0 - STEP and flag.payload["fallback_level"] == "interrupted"
    assert "batch half applied" in flag.payload["reason"]
    assert flag.payload["journal"]["values"] == {"heartbeat": 41}
    assert res.interrupted == {"cycle_id": "t-20211115T1145Z", "state": "half applied",
                               "devices_written": ["plc"], "devices_unconfirmed": ["inv"]}
    assert audit.records[1].payload["interrupted_cycle"] == res.interrupted
    assert audit.records[2].payload["interrupted_cycle"] is None
    assert len(_events(logs, "write_batch_interrupted")) == 1
    assert res.writes_ok and plc.writes == inv.writes == 4  # whole batch again, lease last
    assert not left.path.exists()


def test_unrecorded_batch_stays_noted_while_the_audit_store_refuses(site, tmp_path):
    cycle, _, _, _, audit, _ = make(site)
    cycle.journal = FileWriteJournal(tmp_path / "j.json")

    def refuse(record):
        raise StorageError("disk full", "disk_full")

    audit.append = refuse
    res = run(cycle, T0)
    assert res.writes_ok and res.audit_ok is False
    # killed now: the record is only in memory; a new process flags the applied batch
    restarted, *_, audit2, _ = make(site)
    restarted.journal = FileWriteJournal(tmp_path / "j.json")
    res2 = run(restarted, T0 + STEP)
    assert res2.interrupted["state"] == "applied, not recorded"
    assert audit2.records[0].cycle_id == "t-20211115T1200Z-interrupted"


def test_failing_journal_never_stops_a_write(site):
    class Broken:
        def __getattr__(self, name):
            def fail(*args):
                raise StorageError("read-only file system", "read_only")
            return fail

    cycle, _, plc, inv, audit, _ = make(site)
    cycle.journal = Broken()
    with capture_logs() as logs:
        results = [run(cycle, T0 + k * STEP) for k in range(3)]
    assert all(r.writes_ok and r.level == "mpc" for r in results)
    assert plc.writes == inv.writes == 6  # setpoints, then the lease, each cycle
    assert [e["source"] for e in _events(logs, "source_lost")] == ["journal"]  # once
    # an unreadable journal at start-up is flagged: nobody knows what the last batch did
    flag, *records = audit.records
    assert flag.cycle_id == "unknown-before-t-20211115T1200Z-interrupted"
    assert len(records) == 3 and "unknown" in records[0].payload["interrupted_cycle"]["state"]


def test_dry_run_does_not_touch_the_journal(site, tmp_path):
    left = FileWriteJournal(tmp_path / "j.json")
    left.begin("t-x", T0, ["plc"], {})
    cycle, *_ = make(site, dry_run=True)
    cycle.journal = FileWriteJournal(left.path)
    res = run(cycle, T0)
    assert res.interrupted is None
    assert json.loads(left.path.read_text())["cycle_id"] == "t-x"

