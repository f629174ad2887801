"""Memory of the DSO HTTP API under a flood (issue 11): N padded FlexRequests posted over a real
socket to the in-process uvicorn server, the daemon's pump passing every ``--every`` requests,
as between cycles. Prints the RSS before, the peak and after, and how many got 202 / 429.

The inbox is bounded (``max_pending`` messages and ``max_pending_bytes`` bytes): beyond it the
API answers 429 with Retry-After and keeps what is queued, so RSS stays flat however many arrive.
Usage: python benchmarks/bench_http_inbox.py [--requests 4000] [--pad 200000] [--json FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import uuid
from collections import Counter
from datetime import UTC, datetime, timedelta

import httpx

from adapters.dso.auth import TokenStore
from adapters.dso.http_api import create_app, serve_in_loop
from adapters.dso.http_channel import HttpChannel
from prosumer_daemon.flex.pump import pump
from prosumer_daemon.runtime.chaos import rss_mb

TOKEN = "bench-token-" + "x" * 20
SITE = "bench-site"


def padded(pad: int) -> bytes:
    now = datetime.now(UTC)
    start = now.replace(minute=0, second=0, microsecond=0) + timedelta(hours=2)
    body = {"type": "FlexRequest", "schema_version": "1.0", "sent_at": now.isoformat(),
            "site_id": SITE, "request_id": str(uuid.uuid4()), "revision": 1,
            "window_start": start.isoformat(), "window_end": (start + timedelta(hours=1))
            .isoformat(), "power_kw": 1.0}
    text = json.dumps(body)
    return (text[:-1] + " " * pad + "}").encode()  # whitespace padding: still valid JSON


async def run(n: int, pad: int, every: int, max_pending: int) -> dict:
    from prosumer_daemon.domain.params import FlexParams
    from prosumer_daemon.flex.service import FlexService

    channel = HttpChannel(SITE, max_pending=max_pending)
    service = FlexService(SITE, FlexParams())  # no envelope: every request is answered
    tokens = TokenStore.from_json(json.dumps({"tokens": [
        {"name": "bench", "token": TOKEN, "sites": [SITE]}]}))
    app = create_app(channel, tokens, max_body_bytes=pad + 4096)
    server, task, port = await serve_in_loop(app)
    codes: Counter = Counter()
    gc.collect()
    before = rss_mb()
    peak = before
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=30.0,
                                 headers={"Authorization": f"Bearer {TOKEN}",
                                          "Content-Type": "application/json"}) as client:
        for k in range(n):
            r = await client.post("/v1/requests", content=padded(pad))
            codes[r.status_code] += 1
            if (k + 1) % every == 0:
                pump(channel, service, datetime.now(UTC))  # the daemon's pass
                peak = max(peak, rss_mb())
    pump(channel, service, datetime.now(UTC))
    gc.collect()
    after = rss_mb()
    server.should_exit = True
    await task
    return {"requests": n, "pad_bytes": pad, "pump_every": every, "max_pending": max_pending,
            "status_codes": dict(sorted(codes.items())), "rss_before_mb": round(before, 1),
            "rss_peak_mb": round(peak, 1), "rss_after_mb": round(after, 1),
            "rss_growth_mb": round(after - before, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=4000)
    ap.add_argument("--pad", type=int, default=200_000)
    ap.add_argument("--every", type=int, default=500, help="requests between two pump passes")
    ap.add_argument("--max-pending", type=int, default=1000)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    m = asyncio.run(run(a.requests, a.pad, a.every, a.max_pending))
    print(f"{m['requests']} requests of {m['pad_bytes'] / 1000:.0f} kB, pump every "
          f"{m['pump_every']}: status {m['status_codes']}")
    print(f"RSS {m['rss_before_mb']} MB → peak {m['rss_peak_mb']} MB → after "
          f"{m['rss_after_mb']} MB (growth {m['rss_growth_mb']:+.1f} MB; goal < 50 MB)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(m, f, indent=1)


if __name__ == "__main__":
    main()
