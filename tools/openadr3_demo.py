"""The demo day against an OpenADR 3.1.0 VTN: the DSO's import limit acknowledged, respected and
reported; an infeasible one rejected with a reason; an envelope report every cycle.

1. starts the VTN test double (``adapters.dso.openadr3.vtn_double``) as its own process on
   127.0.0.1 with one VEN client and one BL (the DSO) client, secrets in files (mode 0600);
2. as BL: creates the program, its envelope event and two events in the demo's simulated day
   (the scenario's first local day, Europe/Zurich): an import limit of ``--limit-kw`` (2 kW)
   from 17:00 to 20:00 local, and a power target (the demo VEN's private payload type
   ``X_FLEX_POWER_TARGET``) of ``--infeasible-kw`` (60 kW) from 10:00 to 12:00 local, far
   outside what the building can hold;
3. runs ``prosumer-daemon demo --days N --openadr3-vtn … --openadr3-client-id …
   --openadr3-secret-file …`` (its output in ``OUT/demo.log``);
4. as BL again: reads the reports and prints the answers, the delivery READING per interval
   against the measured grid import (``OUT/timeseries.csv``: ``p_gtb_kw``) and the limit plus
   the tolerance, the number of envelope reports and what the VTN refused (``violations``).

Usage: ``.venv/bin/python tools/openadr3_demo.py [--out openadr3-demo] [--days 1]``. Exit 1 when
a check fails. Touches ``--out`` and the two local processes it starts.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import subprocess
import sys
import time
from datetime import datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adapters.dso.openadr3.vtn_double import BlClient, envelope_event, limit_event  # noqa: E402
from adapters.sim.proxy import free_port  # noqa: E402
from prosumer_daemon.app.demo import DEMO_PROGRAM  # noqa: E402
from prosumer_daemon.simulation.scenario_config import load_scenario  # noqa: E402

TZ = ZoneInfo("Europe/Zurich")
TOLERANCE_KW = 0.5  # the site's flex.tolerance_kw (config/site.example.yaml)
Q = timedelta(minutes=15)


def _secret_file(path: Path, value: str) -> Path:
    path.write_text(value + "\n", encoding="utf-8")
    path.chmod(0o600)
    return path


def _wait(url: str, proc: subprocess.Popen, seconds: float = 30.0) -> None:
    import httpx

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise SystemExit(f"the VTN double exited ({proc.returncode})")
        try:
            httpx.get(url + "/auth/server", timeout=1.0)
            return
        except httpx.HTTPError:
            time.sleep(0.2)
    raise SystemExit("the VTN double did not start")


def _payload(iv: dict, kind: str):
    return next((p["values"] for p in iv["payloads"] if p["type"] == kind), None)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("openadr3-demo"))
    ap.add_argument("--days", type=float, default=1.0)
    ap.add_argument("--limit-kw", type=float, default=2.0)
    ap.add_argument("--infeasible-kw", type=float, default=60.0)
    args = ap.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    ven_secret, bl_secret = secrets.token_urlsafe(24), secrets.token_urlsafe(24)
    clients = out / "vtn-clients.json"
    clients.write_text(json.dumps({"clients": [
        {"client_id": "demo-ven", "secret": ven_secret, "role": "VEN"},
        {"client_id": "demo-dso", "secret": bl_secret, "role": "BL"}]}), encoding="utf-8")
    clients.chmod(0o600)
    secret_file = _secret_file(out / "ven-secret", ven_secret)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    vtn = subprocess.Popen([sys.executable, "-m", "adapters.dso.openadr3.vtn_double", "--port",
                            str(port), "--clients", str(clients), "--token-ttl-s", "60"],
                           cwd=ROOT, stdout=(out / "vtn.log").open("w"), stderr=subprocess.STDOUT)
    try:
        _wait(url, vtn)
        bl = BlClient(url, "demo-dso", bl_secret)
        day = load_scenario("nov-2021").start_utc.astimezone(TZ).date()

        def local(h: int) -> datetime:
            return datetime(day.year, day.month, day.day, h, tzinfo=TZ)

        prog = bl.create_program(DEMO_PROGRAM)
        bl.create_event(envelope_event(prog["id"]))
        lim_start, lim_end = local(17), local(20)
        limit = bl.create_event(limit_event(prog["id"], lim_start, int((lim_end - lim_start) / Q),
                                            args.limit_kw, name="evening import limit"))
        bad = bl.create_event(limit_event(prog["id"], local(10), 8, args.infeasible_kw,
                                          payload_type="X_FLEX_POWER_TARGET",
                                          name="an impossible power target"))
        print(f"VTN {url}: program {prog['id']}; events {limit['id']} (import ≤ "
              f"{args.limit_kw:g} kW {lim_start:%Y-%m-%d %H:%M}–{lim_end:%H:%M} local) and "
              f"{bad['id']} (hold {args.infeasible_kw:g} kW 10:00–12:00 local)", flush=True)
        exe = Path(sys.executable).with_name("prosumer-daemon")
        cmd = [str(exe), "demo", "--days", f"{args.days:g}", "--out", str(out / "demo"),
               "--openadr3-vtn", url, "--openadr3-client-id", "demo-ven",
               "--openadr3-secret-file", str(secret_file)]
        print("running:", " ".join(cmd), flush=True)
        t = time.monotonic()
        with (out / "demo.log").open("w") as log:
            rc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT).returncode
        print(f"demo exited {rc} after {time.monotonic() - t:.0f} s (output: {out / 'demo.log'})")
        tail = (out / "demo.log").read_text().splitlines()[-4:]
        print("  " + "\n  ".join(tail))
        return report(bl, url, out, limit, bad, lim_start, lim_end, args.limit_kw) or rc
    finally:
        vtn.terminate()
        vtn.wait(10)


def report(bl: BlClient, url: str, out: Path, limit: dict, bad: dict, lim_start, lim_end,
           limit_kw: float) -> int:
    import pandas as pd

    reports = bl.reports()
    by = {}
    for r in reports:
        by.setdefault(r["reportName"].split(":")[0], []).append(r)
    ok = True

    def check(cond: bool, text: str) -> None:
        nonlocal ok
        ok &= bool(cond)
        print(("PASS " if cond else "FAIL ") + text)

    print("\nreports on the VTN: " + ", ".join(f"{len(v)} {k}" for k, v in sorted(by.items())))
    for ev, what in ((limit, "import limit"), (bad, "infeasible target")):
        acks = [r for r in by.get("ack", []) if r["eventID"] == ev["id"]]
        for r in acks:
            ivs = r["resources"][0]["intervals"]
            first = ivs[0]
            print(f"  ack on {ev['id']} ({what}): {len(ivs)} intervals "
                  f"{_payload(first, 'X_FLEX_ACK')} {_payload(first, 'X_FLEX_REASON_CODE') or ''}"
                  f" — {(_payload(first, 'X_FLEX_REASON') or [''])[0]}")
    first_acks = [_payload(r["resources"][0]["intervals"][0], "X_FLEX_ACK")[0]
                  for r in by.get("ack", []) if r["eventID"] == limit["id"]]
    bad_acks = [r for r in by.get("ack", []) if r["eventID"] == bad["id"]]
    check(first_acks[:1] == ["ACCEPTED"], f"the import limit is acknowledged ACCEPTED "
                                          f"({first_acks})")
    check(bool(bad_acks) and all(_payload(r["resources"][0]["intervals"][0], "X_FLEX_ACK")
                                 == ["REJECTED"] and _payload(r["resources"][0]["intervals"][0],
                                                              "X_FLEX_REASON_CODE")
                                 for r in bad_acks),
          "the infeasible target is REJECTED with a reason code")
    deliveries = [r for r in by.get("delivery", []) if r["eventID"] == limit["id"]]
    reading = {}
    for r in deliveries:
        for iv in r["resources"][0]["intervals"]:
            reading[iv["intervalPeriod"]["start"]] = _payload(iv, "READING")[0]
    ts_path = out / "demo" / "timeseries.csv"
    if ts_path.exists():
        ts = pd.read_csv(ts_path, parse_dates=["start_utc"])
        ts = ts.set_index("start_utc")
        print("\n  interval (local)  limit  import(measured)  READING  within limit + "
              f"{TOLERANCE_KW}")
        t, largest, n = lim_start, float("-inf"), 0
        while t < lim_end:
            key = pd.Timestamp(t.astimezone(ZoneInfo("UTC")))
            imp = float(ts.loc[key, "p_gtb_kw"]) if key in ts.index else float("nan")
            rd = reading.get(t.astimezone(ZoneInfo("UTC")).strftime("%Y-%m-%dT%H:%M:%SZ"))
            within = imp <= limit_kw + TOLERANCE_KW + 1e-9
            largest = max(largest, imp)
            n += within
            print(f"  {t:%H:%M}            {limit_kw:4.1f}   {imp:8.2f}         "
                  f"{'-' if rd is None else f'{rd:6.2f}'}    {'yes' if within else 'NO'}")
            t += Q
        check(n == int((lim_end - lim_start) / Q), f"measured import ≤ limit + tolerance in "
              f"every interval ({n} of {int((lim_end - lim_start) / Q)}; largest "
              f"{largest:.2f} kW)")
    check(bool(deliveries), f"a delivery READING report for the limit ({len(reading)} intervals)")
    n_env = len(by.get("envelope", []))
    kpis = json.loads((out / "demo" / "kpis.json").read_text()) if (
        out / "demo" / "kpis.json").exists() else {}
    cycles = kpis.get("cycles")
    check(cycles is not None and n_env == cycles, f"{n_env} envelope reports for {cycles} "
                                                  "cycles")
    import httpx

    violations = httpx.get(url + "/_double/violations", timeout=5).json()["violations"]
    check(not violations, f"every request the VEN sent was valid for OpenADR 3.1.0 and its "
                          f"scopes ({len(violations)} refused)")
    for v in violations[:10]:
        print("   ", v[:300])
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
