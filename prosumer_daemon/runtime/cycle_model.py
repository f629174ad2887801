"""What a cycle is given and what it returns: the ports of the phases that are callables
(``ForecastSource``, ``Controller``, ``EnvelopeStage``), the device routes, the options, the
``CycleResult`` (also the audit payload) and small pure helpers on plans and ids. No IO."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan, Setpoints, SolveReport
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.domain.timegrid import iso_utc
from prosumer_daemon.ports import FieldDevice, PointStatus
from prosumer_daemon.runtime.fallback import Level


class ForecastSource(Protocol):
    """Forecasts on the base grid from ``t0_utc`` (weather, carbon, load, PV, DHW, EV)."""

    def __call__(self, t0_utc: datetime) -> Forecasts: ...


class Controller(Protocol):
    def make_step(self, state: PlantState, forecasts: Forecasts) -> Plan: ...


class EnvelopeStage(Protocol):
    """The envelope phase: given this cycle's plan, compute (and, with ``publish``, export) the
    flexibility envelope; return the plan to execute (re-solved when a DSO request was accepted)
    and a JSON-able reference of the envelope (or None)."""

    def __call__(self, state: PlantState, forecasts: Forecasts, plan: Plan, t0_utc: datetime,
                 publish: bool) -> tuple[Plan, dict | None]: ...


#: written only after every setpoint of every device is accepted and verified (DESIGN §6)
LEASE_POINTS = ("heartbeat", "valid_until_epoch_s")
#: an optional writable BOOL: true with each lease, false when the daemon releases the PLC
SUPERVISOR_POINT = "supervisor_enable"

# cycle records kept in memory while the audit store refuses writes (≈ 10 days)
AUDIT_BACKLOG = 1000

@dataclass(frozen=True)
class DeviceRoute:
    """A field device and the logical points its map has; ``heartbeat_mod`` wraps the heartbeat
    counter for this device (2**16 for a UINT register, 2**32 for UDINT)."""

    device: FieldDevice
    points: frozenset[str]
    heartbeat_mod: int = 2**32


def routes_for(devices_and_maps) -> list:
    """A DeviceRoute per (device, point map): its writable points; heartbeat wrap from its
    type (``point map``: ``points[name].writable/.type``, e.g. ``adapters.points.PointMap``)."""
    routes = []
    for dev, pm in devices_and_maps:
        pts = frozenset(n for n, p in pm.points.items() if p.writable)
        hb = pm.points.get("heartbeat")
        mod = 2**16 if hb is not None and hb.type in ("UINT", "INT") else 2**32
        routes.append(DeviceRoute(dev, pts, mod))
    return routes


@dataclass(frozen=True)
class CycleOptions:
    site_id: str = "site"
    solve_deadline_s: float = 60.0
    envelope_deadline_s: float = 60.0
    read_deadline_s: float = 30.0
    forecast_deadline_s: float = 30.0  # the forecast source reads the historian's history too
    audit_deadline_s: float = 30.0
    max_blind_s: float = 7200.0   # every signal unmeasured this long: no MPC, no rules
    previous_plan_max_age_s: float = 7200.0  # an older plan is not followed open loop
    dry_run: bool = False
    cycle_id_suffix: str = ""


@dataclass
class CycleResult:
    """What one cycle did (also the audit payload, see ``payload``)."""

    cycle_id: str
    t0_utc: datetime
    level: str = Level.RELEASE.value
    source: str = ""                       # where the setpoints came from: mpc/previous_plan/rules
    reason: str = ""
    dry_run: bool = False
    state: PlantState | None = None
    degraded: dict[str, str] = field(default_factory=dict)
    forecasts: Forecasts | None = None
    plan: Plan | None = None
    report: SolveReport | None = None
    setpoints: Setpoints | None = None
    envelope: dict | None = None
    values: dict[str, Any] = field(default_factory=dict)      # guarded point values
    adjustments: list[str] = field(default_factory=list)
    written: dict[str, dict[str, PointStatus]] = field(default_factory=dict)  # device → point
    verified: dict[str, bool] = field(default_factory=dict)
    device_errors: dict[str, str] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)  # "device.point" → cause
    lease_withheld: bool = False       # setpoints were refused: no heartbeat/lease written
    timings_s: dict[str, float] = field(default_factory=dict)
    audit_ok: bool | None = None
    interrupted: dict | None = None    # a batch a killed process left half applied (journal)

    @property
    def writes_ok(self) -> bool:
        return bool(self.written) and not self.device_errors and not self.refused and all(
            s.ok for st in self.written.values() for s in st.values()) and all(
            self.verified.values())

    def payload(self) -> dict:
        """The audit payload (JSON-able plain types)."""
        st = self.state
        plan_doc = None
        if self.plan is not None:
            p = self.plan
            plan_doc = {"controller": p.controller, "t0_utc": iso_utc(p.t0_utc), "steps": p.n,
                        "horizon_h": float(np.sum(p.dt_h)),
                        "import_kwh": float(np.sum(p.p_gtb_kw * p.dt_h)),
                        "export_kwh": float(-np.sum(p.p_btg_kw * p.dt_h)),
                        "t_dhw_end_c": float(p.t_dhw_c[-1]),
                        "soc_bat_end_pct": float(p.soc_bat_pct[-1])}
        fc = self.forecasts
        return {
            "cycle_id": self.cycle_id, "t0_utc": iso_utc(self.t0_utc), "dry_run": self.dry_run,
            "fallback_level": self.level, "setpoint_source": self.source, "reason": self.reason,
            "inputs": {
                "state": None if st is None else {
                    "t_room_c": dict(st.t_room_c), "t_dhw_c": st.t_dhw_c,
                    "soc_bat_pct": st.soc_bat_pct, "soc_ev_pct": st.soc_ev_pct,
                    "ev_connected": st.ev_connected},
                "degraded": dict(self.degraded),
                "forecasts": None if fc is None else {
                    "n": fc.n, "t_amb_c_mean": float(np.mean(fc.t_amb_c)),
                    "ci_g_per_kwh_first": float(fc.ci_g_per_kwh[0]),
                    "p_pv_kwh": float(np.sum(fc.p_pv_kw) * fc.dt_base_min / 60.0),
                    "p_fix_kwh": float(np.sum(fc.p_fix_kw) * fc.dt_base_min / 60.0)},
            },
            "plan": plan_doc,
            "solve_report": None if self.report is None else self.report.to_dict(),
            "envelope": self.envelope,
            "setpoints": None if self.setpoints is None else self.setpoints.to_dict(),
            "guarded": dict(self.values), "guard_adjustments": list(self.adjustments),
            "written": {d: {p: {"ok": s.ok, "value": s.value, "error": s.error}
                            for p, s in st.items()} for d, st in self.written.items()},
            "read_back_verified": dict(self.verified),
            "device_errors": dict(self.device_errors),
            "refused": dict(self.refused), "lease_withheld": self.lease_withheld,
            "timings_s": dict(self.timings_s),
            "interrupted_cycle": self.interrupted,
        }




def state_signals(site: SiteParams) -> list[str]:
    """The historian signals the read phase takes (the controller's plant state)."""
    return ([f"t_room_c.{r}" for r in site.room_names]
            + ["t_dhw_c", "soc_bat_pct", "soc_ev_pct", "ev_connected"])


def cycle_id_for(t0_utc: datetime, site_id: str = "site", suffix: str = "") -> str:
    return f"{site_id}-{t0_utc.astimezone(UTC):%Y%m%dT%H%MZ}{suffix}"


def predicted_at(plan: Plan, t0_utc: datetime, signal: str, room: str | None = None
                 ) -> float | None:
    """The plan's predicted value of a state at ``t0_utc`` (linear within a step), or None when
    ``t0_utc`` lies outside the plan. ``signal``: t_room_c (with ``room``), t_dhw_c,
    soc_bat_pct, soc_ev_pct or ev_connected (per step)."""
    hit = plan.step_covering(t0_utc)
    if hit is None:
        return None
    k, start, end = hit
    if signal == "ev_connected":
        return float(plan.ev_connected[k])
    arr = plan.t_room_c[room] if signal == "t_room_c" else getattr(plan, signal)
    w = (t0_utc - start) / (end - start)
    return float((1 - w) * arr[k] + w * arr[k + 1])
