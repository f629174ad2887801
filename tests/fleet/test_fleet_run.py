"""The fleet on a real Dask ``LocalCluster`` of two worker processes: a worker killed (SIGKILL)
while it runs a building, a resumed run, and the aggregate envelope equal to the sum of the
buildings' own envelopes. Tiny buildings (one room, one day, one day of history)."""

import json
import os
import signal
import threading
import time

import pytest

from prosumer_daemon.app.fleet_cmd import fleet
from prosumer_daemon.app.wiring import memory_field
from prosumer_daemon.fleet.report import write_report
from prosumer_daemon.fleet.runner import run_fleet
from prosumer_daemon.fleet.spec import load_fleet
from prosumer_daemon.fleet.store import read_table
from prosumer_daemon.flex.messages import FlexEnvelope
from prosumer_daemon.flex.wire import parse_message

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.slow

FOUR = ("buildings:\n"
        "  - {id: a, rooms: 1, battery_kwh: 0, ev: false}\n"
        "  - {id: b, rooms: 1, tank_l: 200, pv_kwp: 4}\n"
        "  - {id: c, rooms: 1, insulation_scale: 1.5, load_scale: 1.3}\n"
        "  - {id: d, rooms: 1, battery_kwh: 5, ev_shift_h: 2}\n")


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    from prosumer_daemon.fleet.runner import WORKER_ENV

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0", env=WORKER_ENV) as c:
        yield c


def _executing(dask_worker):
    return [str(ts.key) for ts in dask_worker.state.executing]


def test_killed_worker_loses_no_building_and_a_rerun_resumes(cluster, make_spec, tmp_path):
    from distributed import Client

    plan = load_fleet(make_spec(FOUR))
    out = tmp_path / "out"
    result = {}

    def go():
        result["run"] = run_fleet(plan, out, field=memory_field,
                                  scheduler=cluster.scheduler_address)

    worker = threading.Thread(target=go)
    worker.start()
    killed = None
    with Client(cluster.scheduler_address) as client:
        deadline = time.monotonic() + 120
        while killed is None and worker.is_alive() and time.monotonic() < deadline:
            try:
                running = client.run(_executing)
                pids = client.run(os.getpid)
            except Exception:
                running = {}
            for addr, keys in running.items():
                keys = [k for k in keys if k.startswith("fleet-tiny-")]
                if keys and addr in pids:
                    killed = (pids[addr], keys[0])
                    os.kill(pids[addr], signal.SIGKILL)
                    break
            time.sleep(0.05)
    worker.join(timeout=240)
    assert killed is not None, "no building task was seen running"
    run = result["run"]
    assert not run.failed and sorted(run.ran) == ["a", "b", "c", "d"]
    rows = read_table(out / "results.csv")
    assert sorted((r["building"], r["controller"]) for r in rows) == [
        (b, "baseline") for b in "abcd"]
    victim = killed[1].split("-")[2]
    rec = json.loads((out / "records" / f"{victim}.json").read_text())
    assert rec["worker"]["pid"] != killed[0]  # re-run elsewhere (or on the restarted worker)
    assert rec["controllers"]["baseline"]["cycles"] == 96
    for b in "abcd":
        assert (out / f"buildings/{b}/baseline/kpis.json").exists()
        assert (out / f"buildings/{b}/site.yaml").exists()

    # resumed: a building whose record is gone runs again, the others are skipped
    (out / "records" / "c.json").unlink()
    again = run_fleet(plan, out, field=memory_field, scheduler=cluster.scheduler_address)
    assert again.ran == ["c"] and sorted(again.skipped) == ["a", "b", "d"]
    rows = read_table(out / "results.csv")
    assert sorted(r["building"] for r in rows) == ["a", "b", "c", "d"]
    # nothing left to do: no cluster needed
    done = run_fleet(plan, out, field=memory_field, scheduler="tcp://127.0.0.1:9")
    assert done.ran == [] and len(done.skipped) == 4
    write_report(done)
    assert "| a | 1 |" in (out / "report.md").read_text()


def test_aggregate_envelope_is_the_sum_of_the_buildings(cluster, make_spec, tmp_path):
    spec = make_spec("buildings:\n  - {id: e, rooms: 1, battery_kwh: 0, ev: false}\n"
                     "  - {id: f, rooms: 1, battery_kwh: 6}\n",
                     controllers="[mpc]", envelope_at='["18:00"]')
    out = tmp_path / "out"
    run, parts = fleet(spec, out, scheduler=cluster.scheduler_address)
    assert not run.failed and sorted(run.ran) == ["e", "f"]
    agg = parse_message((out / "aggregate-envelope.json").read_text())
    assert isinstance(agg, FlexEnvelope) and agg.site_id == "tiny"
    assert agg.valid_from.isoformat() == "2021-11-17T17:00:00+00:00"
    own = [parse_message((out / f"buildings/{b}/envelope-2021-11-17T1700.json").read_text())
           for b in "ef"]
    for k in range(len(agg.steps) + 1):
        assert agg.energy_bounds.upper_kwh[k] == pytest.approx(
            sum(e.energy_bounds.upper_kwh[k] for e in own))
        assert agg.energy_bounds.lower_kwh[k] == pytest.approx(
            sum(e.energy_bounds.lower_kwh[k] for e in own))
    for k in range(len(agg.steps)):
        assert agg.power_limits_kw.max[k] == pytest.approx(
            sum(e.power_limits_kw.max[k] for e in own))
        assert agg.power_limits_kw.min[k] == pytest.approx(
            sum(e.power_limits_kw.min[k] for e in own))
    rows = read_table(out / "results.csv")
    assert {r["building"] for r in rows} == {"e", "f"}
    for col in ("emission_kg", "emission_kg_corrected", "comfort_kh",
                "ev_departure_shortfall_kwh"):
        assert all(r[col] != "" for r in rows)
    report = (out / "report.md").read_text()
    assert "## Aggregate flexibility" in report and "figures/aggregate-envelope.png" in report
    for f in parts["figures"]:
        assert (out / f).stat().st_size > 0
