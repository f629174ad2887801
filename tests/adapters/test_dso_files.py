"""The folder channel: inbox → archive/rejected, atomic outbox writes, and the pump over it."""

import json
import os
import threading
import time
import uuid
from datetime import timedelta

import pytest

from adapters.dso import files as files_mod
from adapters.dso.files import FileChannel
from prosumer_daemon.flex.pump import publish_envelope, pump
from tests.support.factories import FLEX_SITE as SITE
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req, revocation


@pytest.fixture
def env(tmp_path):
    ch = FileChannel(tmp_path / "dso", clock=lambda: T0)
    svc = make_service()
    publish_envelope(ch, svc, make_envelope())
    return ch, svc


def drop(ch: FileChannel, name: str, content, age_s: float = 5.0):
    """Write an inbox file the way the DSO should (temp + rename) and age it."""
    data = content if isinstance(content, bytes) else json.dumps(content).encode()
    tmp = ch.inbox / f".{name}.tmp"
    tmp.write_bytes(data)
    path = ch.inbox / name
    os.replace(tmp, path)
    t = time.time() - age_s
    os.utime(path, (t, t))
    return path


def answers(ch: FileChannel, rid, kind="FlexRequestResponse") -> list[dict]:
    files = sorted(ch.outbox.glob(f"{kind}-{rid}-r*-*.json"),
                   key=lambda p: (p.name.split("-r")[-1], p.stat().st_mtime_ns))
    return [json.loads(p.read_text()) for p in files]


def code(msg: dict) -> str:
    return msg.get("reason_code") or msg["result"]


def test_envelope_is_published_as_latest_and_by_sequence(env):
    ch, _ = env
    latest = json.loads((ch.outbox / "envelope-latest.json").read_text())
    assert latest["type"] == "FlexEnvelope" and latest["site_id"] == SITE
    assert (ch.outbox / "envelope-1.json").read_text() == (ch.outbox / "envelope-latest.json"
                                                           ).read_text()


def test_valid_request_is_accepted_and_archived(env):
    ch, svc = env
    r = req()
    drop(ch, "req-1.json", r)
    actions = pump(ch, svc, T0)
    assert [a.kind for a in actions] == ["reply", "reply"]
    (resp,) = answers(ch, r["request_id"])
    assert resp["result"] == "ACCEPTED" and resp["revision"] == 1
    (status,) = answers(ch, r["request_id"], "FlexActivationStatus")
    assert status["status"] == "SCHEDULED"
    assert list(ch.inbox.iterdir()) == []
    (archived,) = ch.archive.iterdir()
    assert archived.name.endswith("-req-1.json") and json.loads(archived.read_bytes()) == r


@pytest.mark.parametrize("content, answered", [
    (b"{not json", False),
    (b"[1, 2]", False),
    ({"type": "FlexEnvelope", "schema_version": "1.0"}, False),
    ("wrong_type", True),
    ("extra_key", True),
])
def test_malformed_files_go_to_rejected_with_a_reason(env, content, answered):
    ch, svc = env
    rid = uuid.uuid4()
    if content == "wrong_type":
        content = req(rid=rid, power_kw="lots")
    elif content == "extra_key":
        content = req(rid=rid, colour="blue")
    drop(ch, "bad.json", content)
    actions = pump(ch, svc, T0)
    assert actions[-1].kind == "reject"
    (rejected,) = [p for p in ch.rejected.iterdir() if not p.name.endswith(".reason.txt")]
    reason = rejected.with_name(rejected.name + ".reason.txt").read_text()
    assert reason.strip() and rejected.name.endswith("bad.json")
    assert list(ch.archive.iterdir()) == [] and list(ch.inbox.iterdir()) == []
    got = answers(ch, rid)
    assert [code(m) for m in got] == (["MALFORMED"] if answered else [])
    if answered:
        assert ("power_kw" if "lots" in rejected.read_text() else "colour") in reason


def test_duplicates_conflicts_late_and_overlaps_get_the_right_reason(env):
    ch, svc = env
    rid = uuid.uuid4()
    first = req(start_h=6.0, hours=2.0, rid=rid)
    drop(ch, "a.json", first)
    drop(ch, "b.json", first)  # the same id + revision again
    drop(ch, "c.json", req(start_h=6.0, hours=2.0, rid=rid, power=0.5))  # other content
    drop(ch, "d.json", req(start_h=0.0, hours=1.0))  # starts now: lead time too short
    overlap = req(start_h=7.0, hours=2.0)
    drop(ch, "e.json", overlap)
    drop(ch, "f.json", b"garbage")
    pump(ch, svc, T0)
    got = answers(ch, rid)
    assert [code(m) for m in got] == ["ACCEPTED", "ACCEPTED", "DUPLICATE_CONFLICT"]
    assert got[0]["message_id"] == got[1]["message_id"]  # the same answer
    others = {p.name.split("-r")[0]: json.loads(p.read_text())
              for p in ch.outbox.glob("FlexRequestResponse-*.json")}
    codes = sorted(code(m) for m in others.values())
    assert "LEAD_TIME_TOO_SHORT" in codes and "OVERLAPS_ACTIVE_REQUEST" in codes
    drop(ch, "g.json", req(start_h=10.0, hours=1.0))
    pump(ch, svc, T0 + timedelta(minutes=31))
    assert "ENVELOPE_EXPIRED" in [code(json.loads(p.read_text()))
                                  for p in ch.outbox.glob("FlexRequestResponse-*.json")]
    # nothing accepted was lost: the commitment and its answer file are still there
    assert [w[3] for w in svc.windows()] == [str(rid)]
    assert answers(ch, rid)[0]["result"] == "ACCEPTED"
    assert len(list(ch.archive.iterdir())) == 6 and len(list(ch.rejected.iterdir())) == 2


def test_revocation_file_gives_a_revoked_status(env):
    ch, svc = env
    rid = uuid.uuid4()
    drop(ch, "r.json", req(rid=rid))
    pump(ch, svc, T0)
    drop(ch, "x.json", revocation(rid))
    pump(ch, svc, T0 + timedelta(minutes=5))
    states = [m["status"] for m in answers(ch, rid, "FlexActivationStatus")]
    assert states == ["SCHEDULED", "REVOKED"] and svc.windows() == []
    drop(ch, "y.json", revocation(rid))  # nothing left to revoke: answered with what happened
    pump(ch, svc, T0 + timedelta(minutes=6))
    last = answers(ch, rid, "FlexActivationStatus")[-1]
    assert last["status"] == "REVOKED" and last["reason_code"] == "ALREADY_REVOKED"
    assert "cannot be revoked" in last["reason"]
    assert list(ch.rejected.glob("*.reason.txt")) == []


def test_incomplete_temp_and_fresh_files_are_not_read(env):
    ch, _ = env
    (ch.inbox / ".hidden.json").write_text("{}")
    (ch.inbox / "half.json.tmp").write_text("{")
    (ch.inbox / "notes.txt").write_text("x")
    fresh = ch.inbox / "fresh.json"
    fresh.write_text(json.dumps(req()))  # just modified: may still be being written
    assert ch.receive() == []
    t = time.time() - 1
    os.utime(fresh, (t, t))
    (item,) = ch.receive()
    assert item.meta["name"] == "fresh.json" and json.loads(item.raw)["type"] == "FlexRequest"
    # the writer's dotfiles and temp files stay; anything else is filed aside with a reason
    assert sorted(p.name for p in ch.inbox.iterdir()) == [".hidden.json", "half.json.tmp"]
    (reason,) = ch.rejected.glob("*notes.txt.reason.txt")
    assert "suffix '.txt'" in reason.read_text()


def test_oversized_file_is_rejected_unread(tmp_path):
    ch = FileChannel(tmp_path, max_bytes=1000)
    drop(ch, "big.json", b" " * 1001)
    assert ch.receive() == []
    (reason,) = ch.rejected.glob("*.reason.txt")
    assert "exceeds the limit" in reason.read_text()
    assert len(list(ch.rejected.iterdir())) == 2


def test_outbox_never_shows_a_partial_file(tmp_path):
    ch = FileChannel(tmp_path)
    big = make_envelope().message.model_dump(mode="json")  # ~100 kB of JSON
    stop, bad = threading.Event(), []

    def watch():
        while not stop.is_set():
            for p in ch.outbox.iterdir():
                if p.name.startswith("."):
                    continue
                try:
                    json.loads(p.read_bytes())
                except FileNotFoundError:
                    pass
                except ValueError as err:
                    bad.append((p.name, str(err)))

    t = threading.Thread(target=watch)
    t.start()
    try:
        for k in range(30):
            ch.publish({**big, "sequence": k})
            ch.publish({"type": "FlexActivationStatus", "request_id": "r", "revision": 1,
                        "pad": "x" * 50_000})
    finally:
        stop.set()
        t.join()
    assert bad == []
    assert len(list(ch.outbox.glob("FlexActivationStatus-r-r1-*.json"))) == 30
    assert json.loads((ch.outbox / "envelope-latest.json").read_text())["sequence"] == 29


def test_a_failed_write_leaves_no_file_behind(tmp_path, monkeypatch):
    ch = FileChannel(tmp_path)
    ch.publish({"type": "FlexActivationStatus", "request_id": "r", "revision": 1})

    def boom(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files_mod.os, "replace", boom)
    with pytest.raises(OSError):
        ch.publish({"type": "FlexActivationStatus", "request_id": "r", "revision": 1})
    assert [p.name for p in ch.outbox.iterdir()] == ["FlexActivationStatus-r-r1-1.json"]


# --- each message isolated (issue 11) ------------------------------------------------------------


def test_one_bad_file_among_valid_ones_affects_only_its_own_answer(env):
    ch, svc = env
    bad_id = str(uuid.uuid4())
    # a FlexRequest with a request id and most fields missing: its MALFORMED reason is longer
    # than the schema's 512 characters (it used to escape the pump as a ValidationError)
    drop(ch, "00-bad.json", {"type": "FlexRequest", "schema_version": "1.0",
                             "request_id": bad_id, "x" * 40: 1, "y" * 40: 2, "z" * 40: 3})
    ids = []
    for k in range(14):
        rid = uuid.uuid4()
        ids.append(rid)
        body = req(start_h=1.0 + 0.5 * k, hours=0.25, rid=rid) if k == 7 else \
            {"type": "FlexRequestRevocation", "schema_version": "1.0", "request_id": str(rid),
             "revision": 1, "sent_at": T0.isoformat(), "site_id": SITE}
        drop(ch, f"{k + 1:02d}.json", body, age_s=5.0 - 0.01 * (k + 1))
    pump(ch, svc, T0)
    (bad,) = answers(ch, bad_id)
    assert code(bad) == "MALFORMED" and len(bad["reason"]) <= 512
    assert code(answers(ch, ids[7])[-1]) == "ACCEPTED"  # the valid one, after the bad one
    for k, rid in enumerate(ids):
        if k != 7:  # revocations of requests the building never had: said so, each
            assert code(answers(ch, rid)[-1]) == "UNKNOWN_REQUEST"
    assert list(ch.inbox.iterdir()) == []


def test_a_failure_inside_the_building_rejects_that_message_only(env, monkeypatch):
    ch, svc = env
    first, second = uuid.uuid4(), uuid.uuid4()
    calls = []

    def verify(start, end, p, tol, kind):
        calls.append(p)
        if len(calls) == 1:
            raise RuntimeError("solver exploded")
        return None
    svc.verify = verify
    drop(ch, "a.json", req(start_h=1.0, hours=0.5, rid=first), age_s=6.0)
    drop(ch, "b.json", req(start_h=3.0, hours=0.5, rid=second), age_s=5.0)
    pump(ch, svc, T0)
    (a,) = answers(ch, first)
    assert code(a) == "INTERNAL_ERROR" and "solver exploded" in a["reason"]
    assert code(answers(ch, second)[-1]) == "ACCEPTED"
    (reason,) = ch.rejected.glob("*a.json.reason.txt")
    assert "RuntimeError" in reason.read_text()


def test_upper_case_suffix_and_byte_order_mark_are_accepted(env):
    ch, svc = env
    rid = uuid.uuid4()
    drop(ch, "REQ.JSON", b"\xef\xbb\xbf" + json.dumps(req(rid=rid)).encode())
    pump(ch, svc, T0)
    assert code(answers(ch, rid)[-1]) == "ACCEPTED"


def test_directories_fifos_and_other_files_are_filed_aside_with_a_reason(env):
    ch, svc = env
    (ch.inbox / "sub.json").mkdir()
    os.mkfifo(ch.inbox / "pipe.json")
    (ch.inbox / "notes.xml").write_text("<x/>")
    pump(ch, svc, T0)
    assert list(ch.inbox.iterdir()) == []
    reasons = {p.name: p.read_text() for p in ch.rejected.glob("*.reason.txt")}
    assert len(reasons) == 3
    text = " ".join(reasons.values())
    assert "a directory" in text and "FIFO" in text and "suffix '.xml'" in text
