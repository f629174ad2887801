"""What the operator sees: the daemon's state after each cycle, for the status page and
``/metrics`` (issue 15).

``StatusBoard`` is fed by the service after every cycle (``record``) and every config poll
(``config``); it keeps

* the last ``keep_cycles`` cycles (``CycleSummary``: fallback level, setpoint source, solve
  status and time, phase timings, degraded signals, setpoints written / refused);
* the current plan (the last MPC plan, as JSON-able trajectories per boundary and per step);
* every signal and source with its health: the state signals from the cycle's estimate phase,
  the sources of ``status.json`` (the same document the service writes, not recomputed) and the
  problems the cycle is tracking (forecasts, envelope, journal, writes);
* the DSO side: the accepted windows (``FlexService`` commitments) and the latest envelope;
* the site config version in force and the last rejected edit with its reason (from
  status.json's ``site_config`` entry, kept after a good version replaced it);
* running totals for the metrics: cycles by level, solve statuses, setpoints written and
  refused, metered import / export energy and the emission of the import (the grid meter
  ``p_grid_kw`` of the quarter hour before each cycle, valued at the carbon intensity the
  previous cycle planned that quarter hour with), and duration histograms.

``snapshot()`` is the page's data document (plain JSON types, times ISO UTC); ``metrics()`` the
metric values (``prosumer_daemon.app.metrics`` turns them into Prometheus families).
The board itself is written and read only on the event loop thread (after a cycle, and by the
HTTP handlers on the same loop); what it copies from the FlexService may still be changed by an
envelope phase that timed out in its worker thread, so ``record`` tolerates a collection
changing under it. Touches nothing but the historian port (``meter``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np

from prosumer_daemon import __version__
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.domain.timegrid import QUARTER_HOUR, iso_utc
from prosumer_daemon.runtime.cycle_model import LEASE_POINTS, SUPERVISOR_POINT, CycleResult
from prosumer_daemon.runtime.fallback import Level

#: histogram bucket upper bounds [s] of cycle, phase and solve durations
DURATION_BUCKETS_S = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
                      120.0, 300.0)
PHASES = ("read", "estimate", "forecast", "solve", "envelope", "guard", "write", "record")
METER_DEADLINE_S = 5.0
_NOT_SETPOINTS = frozenset((*LEASE_POINTS, SUPERVISOR_POINT))


def _iso(t: datetime | None) -> str | None:
    return None if t is None else iso_utc(t)


def _r(x: float, nd: int = 3) -> float | None:
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


def _list(a, nd: int = 3) -> list:
    return [_r(v, nd) for v in np.asarray(a, float)]


@dataclass(frozen=True)
class CycleSummary:
    """One cycle as the operator sees it."""

    cycle_id: str
    t0_utc: datetime
    level: str
    source: str
    reason: str
    solve_status: str | None
    solver: str | None
    solve_wall_s: float | None
    timings_s: Mapping[str, float]
    degraded: Mapping[str, str]
    setpoints_written: int
    setpoints_refused: int
    device_errors: Mapping[str, str]
    lease_withheld: bool

    @classmethod
    def of(cls, res: CycleResult) -> CycleSummary:
        rep = res.report
        written = sum(1 for st in res.written.values() for p, s in st.items()
                      if s.ok and p not in _NOT_SETPOINTS)
        return cls(res.cycle_id, res.t0_utc, res.level, res.source, res.reason,
                   None if rep is None else rep.status, None if rep is None else rep.solver,
                   None if rep is None else float(rep.wall_s), dict(res.timings_s),
                   dict(res.degraded), written, len(res.refused), dict(res.device_errors),
                   res.lease_withheld)

    def to_dict(self) -> dict:
        return {"cycle_id": self.cycle_id, "t0_utc": iso_utc(self.t0_utc), "level": self.level,
                "source": self.source, "reason": self.reason,
                "solve_status": self.solve_status, "solver": self.solver,
                "solve_wall_s": None if self.solve_wall_s is None else _r(self.solve_wall_s, 4),
                "timings_s": {k: _r(v, 4) for k, v in self.timings_s.items()},
                "degraded": dict(self.degraded), "setpoints_written": self.setpoints_written,
                "setpoints_refused": self.setpoints_refused,
                "device_errors": dict(self.device_errors),
                "lease_withheld": self.lease_withheld}


@dataclass
class Histogram:
    """Cumulative bucket counts (Prometheus semantics: ``le`` upper bounds, +Inf = count)."""

    bounds: tuple[float, ...] = DURATION_BUCKETS_S
    counts: list[int] = field(default_factory=list)
    sum: float = 0.0
    count: int = 0

    def __post_init__(self) -> None:
        self.counts = [0] * len(self.bounds)

    def observe(self, x: float) -> None:
        x = float(x)
        if not math.isfinite(x):
            return
        self.sum += x
        self.count += 1
        for i, b in enumerate(self.bounds):
            if x <= b:
                self.counts[i] += 1

    def buckets(self) -> list[tuple[str, int]]:
        return [*((f"{b:g}", c) for b, c in zip(self.bounds, self.counts, strict=True)),
                ("+Inf", self.count)]


def plan_view(plan: Plan) -> dict:
    """A plan as the page draws it: boundaries (N + 1) for states and bands, steps (N) for
    powers and carbon intensity. Units in the keys."""
    bounds = [*plan.starts_utc,
              plan.starts_utc[-1] + timedelta(hours=float(plan.dt_h[-1]))]
    tgt = np.asarray(plan.ev_target_soc_pct, float)
    return {
        "controller": plan.controller, "t0_utc": iso_utc(plan.t0_utc),
        "boundaries_utc": [iso_utc(t) for t in bounds],
        "dt_h": _list(plan.dt_h, 4),
        "rooms": {r: {"t_room_c": _list(plan.t_room_c[r]),
                      "lo_c": _list(plan.t_room_lo_c[r]), "hi_c": _list(plan.t_room_hi_c[r]),
                      "phi_sh_kw": _list(plan.phi_sh_kw[r])} for r in plan.t_room_c},
        "dhw": {"t_dhw_c": _list(plan.t_dhw_c), "lo_c": _list(plan.t_dhw_lo_c),
                "hi_c": _list(plan.t_dhw_hi_c), "p_dhw_kw": _list(plan.p_dhw_kw)},
        "battery": {"soc_pct": _list(plan.soc_bat_pct), "min_pct": _r(plan.soc_bat_min_pct),
                    "p_kw": _list(np.asarray(plan.p_bat_ch_kw) + np.asarray(plan.p_bat_ds_kw))},
        "ev": {"soc_pct": _list(plan.soc_ev_pct), "min_pct": _r(plan.soc_ev_min_pct),
               "connected": [bool(v >= 0.5) for v in plan.ev_connected],
               "target_pct": [None if np.isnan(v) else _r(v) for v in tgt],
               "p_kw": _list(np.asarray(plan.p_ev_ch_kw) + np.asarray(plan.p_ev_ds_kw))},
        "grid": {"import_kw": _list(plan.p_gtb_kw), "export_kw": _list(plan.p_btg_kw),
                 "pv_kw": _list(plan.p_pv_kw), "fix_kw": _list(plan.p_fix_kw)},
        "ci_g_per_kwh": _list(plan.ci_g_per_kwh, 1),
        "report": {"status": plan.report.status, "solver": plan.report.solver,
                   "wall_s": _r(plan.report.wall_s, 4),
                   "emissions_kg": _r(plan.report.emissions_kg)},
    }


_BRIEF = ("service", "source", "state", "status", "using", "age_h", "problem", "reason",
          "error")


def _health(value: Any) -> tuple[bool, str]:
    """(ok, detail) of a ``status.json`` source entry: a bool, "ok"/"failed"/…, or a dict with
    ``ok`` / ``status`` (others' entries, e.g. forecast sources, are shown as they are)."""
    if isinstance(value, bool):
        return value, "" if value else "failed"
    if isinstance(value, str):
        return value == "ok", "" if value == "ok" else value
    if isinstance(value, Mapping):
        ok = value.get("ok")
        status = value.get("status", value.get("state"))
        good = ok is True or (ok is None and str(status).lower() in ("ok", "fresh", "good"))
        rest = {k: v for k, v in value.items() if k != "ok" and v is not None}
        brief = {k: rest[k] for k in _BRIEF if k in rest} or rest
        return good, ", ".join(f"{k}: {v}" for k, v in brief.items())
    return False, str(value)


class StatusBoard:
    """The operator's view of one daemon (module doc). ``site_id``, ``rooms``, ``timezone``
    (the site's, for the page's clock times): for the page; ``config_path`` /
    ``config_version``: the site file in force at start (later versions and rejected edits
    come from status.json's ``site_config`` entry)."""

    def __init__(self, site_id: str, rooms: list[str], *, timezone: str = "UTC",
                 config_path: str = "", config_version: str | None = None,
                 keep_cycles: int = 12, started_utc: datetime | None = None):
        now = started_utc or datetime.now(UTC)
        self.site_id, self.rooms, self.timezone = site_id, list(rooms), timezone
        self.started_utc = now
        self.cycles: deque[CycleSummary] = deque(maxlen=keep_cycles)
        self.plan: dict | None = None
        self.signals: dict[str, str] = {}          # state signal → problem ("" = ok)
        self.tracked: dict[str, str] = {}          # the cycle's active source problems
        self.known: tuple[str, ...] = ()           # the cycle's other sources
        self.status_doc: dict = {}                 # the status.json document last written
        self.dso: dict = {"windows": [], "next_window": None, "envelope": None,
                          "answers": {}}
        self.config: dict = {"path": config_path, "version": config_version,
                             "since_utc": iso_utc(now), "reloads": 0, "warnings": [],
                             "rejected_now": False, "last_rejected": None}
        self.by_level: Counter[str] = Counter()
        self.solve_status: Counter[str] = Counter()
        self.setpoints_written = 0
        self.setpoints_refused = 0
        self.import_kwh = self.export_kwh = self.emission_kg = 0.0
        self.meter_intervals: Counter[str] = Counter()  # "ok", "missing"
        self.cycle_s, self.solve_s = Histogram(), Histogram()
        self.phase_s = {p: Histogram() for p in PHASES}
        self.last: CycleSummary | None = None
        self._ci_planned: dict[datetime, float] = {}  # quarter hour → planned ci [g/kWh]
        self._meter_busy: asyncio.Future | None = None

    # --- what the service tells it ------------------------------------------------------------

    def record(self, res: CycleResult, *, status_doc: Mapping | None = None,
               tracked: Mapping[str, str] | None = None, known: tuple[str, ...] = (),
               last_plan: Plan | None = None, flex=None) -> None:
        """After a cycle: ``status_doc`` is the status.json document written for it,
        ``tracked`` the cycle's active source problems (``Cycle.problems``), ``known`` the
        sources it has beyond status.json's (shown ok unless tracked), ``last_plan`` the plan
        in force, ``flex`` the envelope stage (its FlexService)."""
        s = CycleSummary.of(res)
        self.last = s
        self.cycles.appendleft(s)
        self.by_level[s.level] += 1
        if s.solve_status:
            self.solve_status[s.solve_status] += 1
        self.setpoints_written += s.setpoints_written
        self.setpoints_refused += s.setpoints_refused
        if "total" in res.timings_s:
            self.cycle_s.observe(res.timings_s["total"])
        for p, h in self.phase_s.items():
            if p in res.timings_s:
                h.observe(res.timings_s[p])
        if res.report is not None and res.source == "mpc":
            self.solve_s.observe(res.report.wall_s)
        self.signals = {sig: "" for sig in self._state_signals()}
        self.signals.update(res.degraded)
        self.tracked = dict(tracked or {})
        self.known = tuple(known)
        self.status_doc = dict(status_doc or {})
        self._site_config(self.status_doc.get("site_config"), res.t0_utc)
        plan = res.plan if res.source == "mpc" and res.plan is not None else last_plan
        if plan is not None:
            self.plan = {**plan_view(plan), "current": plan is res.plan}
        if res.forecasts is not None:  # the carbon intensity of the quarter hour from t0
            self._ci_planned[res.t0_utc] = float(res.forecasts.ci_g_per_kwh[0])
        for t in [t for t in self._ci_planned if t < res.t0_utc - 4 * QUARTER_HOUR]:
            del self._ci_planned[t]
        if flex is not None:  # RuntimeError: a timed-out envelope thread still changes the
            with contextlib.suppress(RuntimeError):  # requests; the next cycle shows them
                self._flex(flex, res.t0_utc)

    def _site_config(self, doc, now: datetime) -> None:
        """The site file as status.json reports it (``path``, ``version``, ``warnings``,
        ``rejected``: the edit rejected now, or None); the last rejected edit is kept after a
        good version replaced it."""
        if not isinstance(doc, Mapping):
            return
        c = self.config
        version = doc.get("version")
        if version is not None and c["version"] is not None and version != c["version"]:
            c["reloads"] += 1
            c["since_utc"] = iso_utc(now)
        c["path"] = str(doc.get("path") or c["path"])
        c["version"] = version if version is not None else c["version"]
        c["warnings"] = list(doc.get("warnings") or [])
        rej = doc.get("rejected")
        c["rejected_now"] = isinstance(rej, Mapping)
        if isinstance(rej, Mapping):
            problems = rej.get("problems") or [rej.get("message", "")]
            c["last_rejected"] = {"at_utc": rej.get("at_utc"), "version": rej.get("version"),
                                  "reason": "\n".join(str(p) for p in problems)}

    def _state_signals(self) -> list[str]:
        return ([f"t_room_c.{r}" for r in self.rooms]
                + ["t_dhw_c", "soc_bat_pct", "soc_ev_pct", "ev_connected"])

    def _flex(self, flex, now: datetime) -> None:
        svc = getattr(getattr(flex, "agent", None), "service", None)
        if svc is None:
            return
        windows = []
        for c in list(svc.commitments.values()):
            windows.append({"request_id": str(c.key), "revision": c.request.revision,
                            "start_utc": iso_utc(c.start), "end_utc": iso_utc(c.end),
                            "power_kw": _r(c.request.power_kw), "tolerance_kw": _r(c.tolerance_kw),
                            "state": str(getattr(c.state, "value", c.state))})
        windows.sort(key=lambda w: w["start_utc"])
        upcoming = [w for w in windows if w["state"] in ("SCHEDULED", "STARTED")
                    and w["end_utc"] > iso_utc(now)]
        answers = Counter(str(getattr(r.result, "value", r.result))
                          for _, r in list(svc.responses.values()))
        env = svc.latest
        env_doc = None
        if env is not None:
            m = env.message
            env_doc = {"envelope_id": str(m.envelope_id), "sequence": m.sequence,
                       "valid_from_utc": _iso(m.valid_from), "valid_until_utc": _iso(m.valid_until),
                       "t0_utc": iso_utc(env.t0_utc),
                       "starts_utc": [iso_utc(env.t0_utc + k * QUARTER_HOUR)
                                      for k in range(env.n + 1)],
                       "p_min_kw": _list(env.p_min_kw), "p_max_kw": _list(env.p_max_kw),
                       "committed_kw": _list(env.committed_kw),
                       "upper_kwh": _list(env.upper_kwh), "lower_kwh": _list(env.lower_kwh),
                       "committed_cum_kwh": _list(env.committed_cum_kwh)}
        self.dso = {"windows": windows, "next_window": upcoming[0] if upcoming else None,
                    "envelope": env_doc, "answers": dict(answers)}

    async def meter(self, historian, t0_utc: datetime) -> None:
        """Add the metered import / export of [t0 − 15 min, t0) (``p_grid_kw``, mean of the
        samples' positive / negative parts × 0.25 h) and the import's emission at the carbon
        intensity planned for that quarter hour (none known: energy only). No reading, a failed
        or slow one (``METER_DEADLINE_S``; one at a time): the interval counts as missing."""
        start = t0_utc - QUARTER_HOUR
        if self._meter_busy is not None and not self._meter_busy.done():
            self.meter_intervals["missing"] += 1
            return
        fut = asyncio.ensure_future(asyncio.to_thread(historian.history, "p_grid_kw", start,
                                                      t0_utc))
        fut.add_done_callback(lambda f: f.cancelled() or f.exception())
        self._meter_busy = fut
        try:
            rows = await asyncio.wait_for(asyncio.shield(fut), METER_DEADLINE_S)
        except Exception:  # noqa: BLE001 — metering is for the operator; the cycle goes on
            rows = []
        vals = [float(v) for _, v in rows if math.isfinite(float(v))]
        if not vals:
            self.meter_intervals["missing"] += 1
            return
        dt_h = QUARTER_HOUR.total_seconds() / 3600.0
        imp = sum(max(v, 0.0) for v in vals) / len(vals) * dt_h
        self.import_kwh += imp
        self.export_kwh += sum(max(-v, 0.0) for v in vals) / len(vals) * dt_h
        ci = self._ci_planned.get(start)
        if ci is not None:
            self.emission_kg += imp * ci / 1000.0
        self.meter_intervals["ok"] += 1

    # --- what the page and /metrics read ------------------------------------------------------

    def sources(self) -> list[dict]:
        """Every source with its health: status.json's ``sources`` (and any other mapping of
        sources in it, e.g. forecast sources), then what the cycle is tracking."""
        out: dict[str, dict] = {}
        for key, val in self.status_doc.items():
            if key == "sources" or (key.endswith("_sources") and isinstance(val, Mapping)):
                group = "" if key == "sources" else key.removesuffix("_sources") + ":"
                for name, v in val.items():
                    ok, detail = _health(v)
                    out[group + name] = {"name": group + name, "ok": ok, "detail": detail}
        for name in self.known:
            out.setdefault(name, {"name": name, "ok": True, "detail": ""})
        for name, problem in self.tracked.items():
            cur = out.get(name)
            if cur is None or cur["ok"]:
                out[name] = {"name": name, "ok": False, "detail": problem}
        return sorted(out.values(), key=lambda s: (s["ok"], s["name"]))

    def snapshot(self, now_utc: datetime | None = None) -> dict:
        now = now_utc or datetime.now(UTC)
        last = self.last
        return {
            "schema": 1, "site_id": self.site_id, "version": __version__,
            "generated_utc": iso_utc(now), "started_utc": iso_utc(self.started_utc),
            "rooms": list(self.rooms), "timezone": self.timezone,
            "fallback_level": None if last is None else last.level,
            "last_cycle": None if last is None else last.to_dict(),
            "cycles": [c.to_dict() for c in self.cycles],
            "signals": [{"name": k, "ok": not v, "detail": v} for k, v in self.signals.items()],
            "sources": self.sources(),
            # the forecast inputs the plan stands on when degraded (status.json's, issue 14)
            "plan_level": self.status_doc.get("plan_level"),
            "degraded_inputs": dict(self.status_doc.get("degraded_inputs") or {}),
            "plan": self.plan, "dso": self.dso, "config": dict(self.config),
            "totals": self.totals(),
        }

    def totals(self) -> dict:
        return {"cycles": sum(self.by_level.values()), "by_level": dict(self.by_level),
                "solve_status": dict(self.solve_status),
                "setpoints_written": self.setpoints_written,
                "setpoints_refused": self.setpoints_refused,
                "import_kwh": _r(self.import_kwh, 4), "export_kwh": _r(self.export_kwh, 4),
                "emission_kg": _r(self.emission_kg, 4),
                "meter_intervals": dict(self.meter_intervals)}

    def metrics(self) -> dict:
        """The values behind ``/metrics`` (plain data; see ``prosumer_daemon.app.metrics``)."""
        last = self.last
        degraded = sorted(k for k, v in self.signals.items() if v)
        return {
            "site_id": self.site_id, "version": __version__,
            "cycles_by_level": {lv.value: self.by_level.get(lv.value, 0) for lv in Level},
            "fallback_rank": None if last is None or last.level not in set(Level) else
            Level(last.level).rank,
            "fallback_level": None if last is None else last.level,
            "last_cycle_epoch_s": None if last is None else last.t0_utc.timestamp(),
            "last_solve_status": None if last is None else last.solve_status,
            "solve_status": dict(self.solve_status),
            "cycle_s": self.cycle_s, "solve_s": self.solve_s, "phase_s": self.phase_s,
            "signals": {k: not v for k, v in self.signals.items()},
            "degraded_signals": degraded,
            "sources": {s["name"]: s["ok"] for s in self.sources()},
            "setpoints_written": self.setpoints_written,
            "setpoints_refused": self.setpoints_refused,
            "import_kwh": self.import_kwh, "export_kwh": self.export_kwh,
            "emission_kg": self.emission_kg, "meter_intervals": dict(self.meter_intervals),
            "dso_requests": Counter(w["state"] for w in self.dso["windows"]),
            "dso_answers": dict(self.dso.get("answers", {})),
            "config_rejected": bool(self.config["rejected_now"]),
            "config_reloads": self.config["reloads"],
        }
