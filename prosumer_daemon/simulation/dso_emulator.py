"""The emulated DSO (the paper's): reads published envelopes, issues requests — scripted, or
random inside or outside the envelope — and checks the answers and the delivery. Pure: it works on
messages; the channel (files, HTTP) is the caller's.

Random requests inside the envelope take a start at least the lead time ahead, a hold length the
bands allow and a power inside that band (shrunk by a margin so rounding cannot push it out).
Outside requests either ask for more power than the limits (expect POWER_LIMIT) or hold a feasible
power longer than f(τ, P) (expect OUTSIDE_ENVELOPE).

:func:`sample_boundary` probes the envelope's edge instead (the soundness measurement): a power at
a band's edge held exactly f(τ, P) (inside) or f(τ, P) + one step (outside), or a power just
outside the band (outside).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.flex.bands import Bands, duration_steps


@dataclass(frozen=True)
class Planned:
    """A request the emulator sent, with the answer it expects."""

    message: dict
    expect: str  # "ACCEPTED" or a reason code

    @property
    def request_id(self) -> str:
        return self.message["request_id"]


def _request(site_id: str, env_id: str, start: datetime, steps: int, power: float,
             sent: datetime, tolerance_kw: float | None) -> dict:
    msg = {"type": "FlexRequest", "schema_version": "1.0", "sent_at": sent.isoformat(),
           "site_id": site_id, "request_id": str(uuid.uuid4()), "revision": 1,
           "envelope_id": env_id, "window_start": start.isoformat(),
           "window_end": (start + steps * QUARTER_HOUR).isoformat(), "power_kw": round(power, 3)}
    if tolerance_kw is not None:
        msg["tolerance_kw"] = tolerance_kw
    return msg


def sample_request(env: dict, bands: Bands, rng: np.random.Generator, now: datetime, *,
                   inside: bool = True, lead_steps: int = 2, max_steps: int = 16,
                   busy: list[tuple[datetime, datetime]] = (),
                   tolerance_kw: float | None = None) -> Planned | None:
    """One random request from a FlexEnvelope message ``env`` (as a dict) and its ``bands``."""
    t0 = datetime.fromisoformat(env["valid_from"].replace("Z", "+00:00"))
    n = len(env["steps"])
    lead = max(lead_steps, int(np.ceil((now - t0) / QUARTER_HOUR)) + lead_steps)
    starts = [i for i in range(lead, n - 1) if bands.bands[i]
              and not any(t0 + i * QUARTER_HOUR < e and s < t0 + (i + 1) * QUARTER_HOUR
                          for s, e in busy)]
    if not starts:
        return None
    for _ in range(50):
        i = int(rng.choice(starts))
        k_max = min(len(bands.bands[i]), max_steps, n - i)
        k = int(rng.integers(1, k_max + 1))
        start = t0 + i * QUARTER_HOUR
        if any(start < e and s < start + k * QUARTER_HOUR for s, e in busy):
            continue
        lo, hi = bands.bands[i][k - 1]
        if inside:
            margin = min(0.05, 0.25 * (hi - lo))
            p = (float(rng.uniform(lo + margin, hi - margin)) if hi - lo > 2 * margin
                 else (lo + hi) / 2)
            return Planned(_request(env["site_id"], env["envelope_id"], start, k, p, now,
                                    tolerance_kw), "ACCEPTED")
        if rng.random() < 0.5:
            p_max = max(env["power_limits_kw"]["max"][i: i + k])
            return Planned(_request(env["site_id"], env["envelope_id"], start, k,
                                    p_max + 1.0 + float(rng.uniform(0, 5)), now, tolerance_kw),
                           "POWER_LIMIT")
        p = float(rng.uniform(lo, hi)) if hi > lo else lo
        f = duration_steps(bands, i, p)
        if i + f + 1 > n:
            continue  # it could be held to the horizon's end: nothing longer to ask inside it
        return Planned(_request(env["site_id"], env["envelope_id"], start, f + 1, p, now,
                                tolerance_kw), "OUTSIDE_ENVELOPE")
    return None


EDGE_KW = 0.2  # "just outside" a band


def sample_boundary(env: dict, bands: Bands, rng: np.random.Generator, now: datetime, *,
                    lead_steps: int = 2, max_steps: int = 16,
                    busy: list[tuple[datetime, datetime]] = (),
                    tolerance_kw: float | None = None) -> Planned | None:
    """One request on the boundary of the envelope (see the module docstring)."""
    t0 = datetime.fromisoformat(env["valid_from"].replace("Z", "+00:00"))
    n = len(env["steps"])
    lead = max(lead_steps, int(np.ceil((now - t0) / QUARTER_HOUR)) + lead_steps)
    starts = [i for i in range(lead, n - 1) if bands.bands[i]]
    for _ in range(50):
        if not starts:
            return None
        i = int(rng.choice(starts))
        k_max = min(len(bands.bands[i]), max_steps, n - i)
        k = int(rng.integers(1, k_max + 1))
        lo, hi = bands.bands[i][k - 1]
        edge = hi if rng.random() < 0.5 else lo
        kind = int(rng.integers(0, 3))
        if kind == 2:  # just outside the band, the band's own duration
            p = edge + (EDGE_KW if edge == hi else -EDGE_KW)
            steps, expect = k, "OUTSIDE_ENVELOPE"
        else:
            p = edge
            f = duration_steps(bands, i, p)
            steps, expect = (f, "ACCEPTED") if kind == 0 else (f + 1, "OUTSIDE_ENVELOPE")
            if steps < 1 or i + steps > n:
                continue
        start = t0 + i * QUARTER_HOUR
        if any(start < e and s < start + steps * QUARTER_HOUR for s, e in busy):
            continue
        return Planned(_request(env["site_id"], env["envelope_id"], start, steps, p, now,
                                tolerance_kw), expect)
    return None


@dataclass
class Ledger:
    """What the emulator sent and what came back."""

    planned: dict[str, Planned] = field(default_factory=dict)
    answers: dict[str, dict] = field(default_factory=dict)
    reports: dict[str, dict] = field(default_factory=dict)

    def sent(self, p: Planned) -> None:
        self.planned[p.request_id] = p

    def receive(self, msg: dict) -> None:
        rid = str(msg.get("request_id", ""))
        if msg.get("type") == "FlexRequestResponse":
            self.answers[rid] = msg
        elif msg.get("type") == "FlexDeliveryReport":
            self.reports[rid] = msg

    def check(self) -> dict:
        """Per request: expected vs got; and the share of accepted requests delivered."""
        rows, right = [], 0
        for rid, p in self.planned.items():
            a = self.answers.get(rid)
            got = None if a is None else (a.get("reason_code") or a.get("result"))
            ok = got == p.expect
            right += ok
            rep = self.reports.get(rid)
            rows.append({"request_id": rid, "expect": p.expect, "got": got, "as_expected": ok,
                         "deficiency_kwh": None if rep is None
                         else rep["summary"]["deficiency_kwh"]})
        return {"sent": len(self.planned), "answered": len(self.answers),
                "as_expected": right, "requests": rows}
