"""The paper's flexibility experiment in the virtual testbed: every cycle the MPC's envelope is
published to an in-memory FlexService; scripted DSO requests arrive at their send time, are
validated against the current envelope and re-verified by an MPC solve; accepted windows are
tracked by the MPC (immediate re-solve); delivery is measured on the twin. Pure orchestration of
core parts (no IO)."""

from __future__ import annotations

import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime, timedelta

import numpy as np
import pandas as pd

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.errors import SolveError
from prosumer_daemon.flex.bands import duration_steps
from prosumer_daemon.flex.envelope import Envelope, build_envelope
from prosumer_daemon.flex.service import FlexService
from prosumer_daemon.optimization.envelope import EnvelopeProblems
from prosumer_daemon.optimization.mpc import MpcController, TrackingWindow

# a request may add at most this much planned comfort deficit over the horizon (K·h), compared with
# the plan without it: per room, and for the tank
MAX_ROOM_EXTRA_KH = 0.25
MAX_TANK_EXTRA_KH = 0.5
# a delivered request "kept comfort" if no room lost more than this during its window + rebound
COMFORT_KEPT_KH = 0.1
HARD_TOL_KW = 0.01  # "the request as a hard constraint" in the under-promise check
ENVELOPE_TIMES_KEEP = 10_000  # FlexAgent.envelope_s: the last envelope timings (≈ 100 days)


def deficit_kh(plan: Plan) -> dict[str, float]:
    """Planned K·h below the (planning) lower bounds per room and for the tank ("dhw")."""
    dt = plan.dt_h
    out = {r: float(np.sum(np.maximum(plan.t_room_lo_c[r][1:] - t[1:], 0.0) * dt))
           for r, t in plan.t_room_c.items()}
    out["dhw"] = float(np.sum(np.maximum(plan.t_dhw_lo_c[1:] - plan.t_dhw_c[1:], 0.0) * dt))
    return out


@dataclass(frozen=True)
class ScriptedRequest:
    """A DSO request of the experiment: hold ``power_kw`` from start to end, sent at sent_utc."""

    start_utc: datetime
    end_utc: datetime
    power_kw: float
    sent_utc: datetime
    tolerance_kw: float | None = None


@dataclass(frozen=True)
class RandomDso:
    """The emulated DSO sending ``count`` random requests, one every ``every_h`` hours from the
    first cycle, ``inside_share`` of them sampled inside the current envelope (seeded).
    ``boundary``: sample on the envelope's edge instead (``dso_emulator.sample_boundary``)."""

    count: int
    seed: int = 0
    every_h: float = 6.0
    inside_share: float = 0.75
    boundary: bool = False


@dataclass(frozen=True)
class SampledRequest(ScriptedRequest):
    """A request of the random DSO, with the answer the envelope predicts."""

    expect: str | None = None


@dataclass
class RequestLog:
    request: ScriptedRequest
    request_id: uuid.UUID
    expect: str | None = None
    decision: str = ""
    reason_code: str | None = None
    reason: str = ""
    envelope_duration_h: float | None = None
    response_s: float | None = None  # request received → new setpoints
    # rejected by the envelope (OUTSIDE_ENVELOPE, POWER_LIMIT): would the verification solve,
    # with the request as a hard constraint, have found it feasible? (the under-promise check)
    verification_feasible: bool | None = None


@dataclass
class FlexAgent:
    """Envelope export and DSO request handling around an MpcController."""

    site: SiteParams
    mpc: MpcController
    requests: list[ScriptedRequest]
    site_id: str = "virtual-site"
    random_dso: RandomDso | None = None
    service: FlexService = field(init=False)
    logs: list[RequestLog] = field(default_factory=list)
    envelopes: int = 0
    check_rejections: bool = False  # re-check envelope rejections by a verification solve
    # re-solve the MPC after an acceptance instead of executing the verification plan (the
    # behaviour before issue 11; kept as the benchmark's baseline)
    resolve_after_accept: bool = False
    envelope_s: deque[float] = field(
        default_factory=lambda: deque(maxlen=ENVELOPE_TIMES_KEEP))

    def __post_init__(self) -> None:
        self.service = FlexService(self.site_id, self.site.flex, verify=self._verify)
        self.verified_plan: Plan | None = None  # the last accepted request's verification plan
        self._problems: dict = {}
        self._pending = sorted(self.requests, key=lambda r: r.sent_utc)
        self._state: PlantState | None = None
        self._fc: Forecasts | None = None
        self._plan: Plan | None = None
        self._rng = np.random.default_rng(self.random_dso.seed if self.random_dso else 0)
        self._next_random: datetime | None = None
        self._random_sent = 0

    def _bounds_problems(self) -> EnvelopeProblems:
        key = self.mpc.grid
        if key not in self._problems:
            self._problems = {key: EnvelopeProblems(self.site, key)}
        return self._problems[key]

    def envelope(self, plan: Plan, fc: Forecasts) -> Envelope:
        t = time.perf_counter()
        bounds = self._bounds_problems().bounds(self.mpc.last_inputs, plan)
        accepted = tuple(uuid.UUID(w[3]) for w in self.service.windows())
        env = build_envelope(self.site, self.site_id, plan, bounds, fc,
                             self.service.next_sequence(), accepted=accepted,
                             energy_margin_rel=self.service.energy_margin_rel)
        self.service.publish(env)
        self.envelopes += 1
        self.envelope_s.append(time.perf_counter() - t)
        return env

    def _verification(self, start: datetime, end: datetime, p: float, tol: float
                      ) -> tuple[str | None, Plan | None]:
        """The verification solve and its comfort check: (problem or None, plan)."""
        try:
            plan = self.mpc.verify(self._state, self._fc, TrackingWindow(start, end, p), tol,
                                   accepted=self._windows())
        except SolveError as err:
            return f"the building cannot hold {p:g} kW ± {tol:g} kW: {err}", None
        with_req, without = deficit_kh(plan), deficit_kh(self._plan)
        for name, kh in with_req.items():
            extra = kh - without[name]
            limit = MAX_TANK_EXTRA_KH if name == "dhw" else MAX_ROOM_EXTRA_KH
            if extra > limit:
                what = "the tank" if name == "dhw" else f"room {name}"
                return f"{what} would lose {extra:.2f} K·h more comfort than without it", plan
        return None, plan

    def _verify(self, start: datetime, end: datetime, p: float, tol: float) -> str | None:
        """Re-verify with the request as a hard constraint, together with every request accepted
        so far — earlier ones of the same batch included (the service registers an accepted
        request at once) — and refuse it if the building cannot hold them all or if it costs
        comfort the plan without it would not lose. An accepted request's verification plan
        becomes the plan the next request is compared with, and the cycle's plan
        (``verified_plan``): no second solve."""
        problem, plan = self._verification(start, end, p,
                                           tol * self.site.flex.plan_tolerance_share)
        if problem is None:
            self._plan = self.verified_plan = plan
        return problem

    def after_plan(self, state: PlantState, fc: Forecasts, plan: Plan) -> Plan:
        """Publish this cycle's envelope, take the requests due, re-solve if one was accepted."""
        self._state, self._fc, self._plan = state, fc, plan
        self.verified_plan = None
        env = self.envelope(plan, fc)
        t0 = fc.t0_utc
        accepted = False
        self._sample_random(env, t0)
        while self._pending and self._pending[0].sent_utc <= t0:
            r = self._pending.pop(0)
            t = time.perf_counter()
            log = RequestLog(request=r, request_id=uuid.uuid4(),
                             expect=getattr(r, "expect", None))
            i = env.index_of(r.start_utc)
            if i is not None and i < env.n:
                log.envelope_duration_h = duration_steps(env.bands, i, r.power_kw) * 0.25
            msg = {"type": "FlexRequest", "schema_version": "1.0", "sent_at": r.sent_utc,
                   "site_id": self.site_id, "request_id": str(log.request_id), "revision": 1,
                   "envelope_id": str(env.id), "window_start": r.start_utc,
                   "window_end": r.end_utc, "power_kw": r.power_kw,
                   "tolerance_kw": r.tolerance_kw}
            resp = self.service.request(_as_request(msg), t0)
            log.decision, log.reason = resp.result, resp.reason
            log.reason_code = resp.reason_code.value if resp.reason_code else None
            if log.reason_code in ("OUTSIDE_ENVELOPE", "POWER_LIMIT") and self.check_rejections:
                # the request held hard (the envelope is for the exact power, the tolerance
                # is the delivery's): could the building have done it, comfort kept?
                problem, _ = self._verification(r.start_utc, r.end_utc, r.power_kw,
                                                HARD_TOL_KW)
                log.verification_feasible = problem is None
            if resp.result == "ACCEPTED":
                accepted = True
                self.mpc.set_windows(self._windows())
                plan = (self.mpc.make_step(state, fc) if self.resolve_after_accept
                        else self.verified_plan)  # holds every accepted request: no re-solve
                log.response_s = time.perf_counter() - t
            self.logs.append(log)
        if not accepted:
            self.mpc.set_windows(self._windows())
        return plan

    def _sample_random(self, env: Envelope, t0: datetime) -> None:
        d = self.random_dso
        if d is None or self._random_sent >= d.count:
            return
        if self._next_random is None:
            self._next_random = t0
        if t0 < self._next_random:
            return
        from prosumer_daemon.flex.dso_emulator import sample_boundary, sample_request

        busy = [(s, e) for s, e, _, _ in self.service.windows()]
        doc = env.message.model_dump(mode="json")
        if d.boundary:
            p = sample_boundary(doc, env.bands, self._rng, t0, busy=busy)
        else:
            inside = self._rng.random() < d.inside_share
            p = sample_request(doc, env.bands, self._rng, t0, inside=inside, busy=busy)
        self._next_random = t0 + timedelta(hours=d.every_h)
        if p is None:
            return
        self._random_sent += 1
        m = p.message
        self._pending.insert(0, SampledRequest(
            datetime.fromisoformat(m["window_start"]), datetime.fromisoformat(m["window_end"]),
            m["power_kw"], t0, None, p.expect))

    def _windows(self) -> list[TrackingWindow]:
        return [TrackingWindow(s, e, p, rid) for s, e, p, rid in self.service.windows()]

    def after_step(self, t0: datetime, p_flex_kw: float) -> None:
        self.service.record(t0, p_flex_kw, t0 + timedelta(minutes=15))
        self.mpc.set_windows(self._windows())


def _as_request(msg: dict):
    from prosumer_daemon.flex.messages import FlexRequest

    return FlexRequest.model_validate({k: v for k, v in msg.items() if v is not None})


def flex_kpis(agent: FlexAgent, df: pd.DataFrame, rooms: list[str],
              reference: pd.DataFrame | None = None) -> list[dict]:
    """Per request: decision, tracking error, energies, comfort during/after, end states.

    With ``reference`` (the same controller's run without requests, on identical inputs) the
    comfort lost and the import after the window are also given relative to it — what the
    request changed, not what the week did anyway (e.g. room 273's window openings)."""
    out = []
    starts = pd.DatetimeIndex(df["start_utc"])
    rebound = timedelta(hours=agent.site.flex.rebound_horizon_h)
    for log in agent.logs:
        r = log.request
        e = {"window_start": r.start_utc.isoformat(), "window_end": r.end_utc.isoformat(),
             "power_kw": r.power_kw, "sent_at": r.sent_utc.isoformat(),
             "expected": log.expect,
             "as_expected": None if log.expect is None else
             (log.decision if log.decision == "ACCEPTED" else log.reason_code) == log.expect,
             "decision": log.decision, "reason_code": log.reason_code, "reason": log.reason,
             "envelope_duration_h": log.envelope_duration_h,
             "request_to_setpoints_s": log.response_s,
             "verification_feasible": log.verification_feasible}
        c = agent.service.commitments.get(log.request_id)
        if c is not None:
            win = (starts >= r.start_utc) & (starts < r.end_utc)
            after = (starts >= r.end_utc) & (starts < r.end_utc + rebound)
            w = df[win]
            err = w["p_flex_kw"].to_numpy(float) - r.power_kw
            tol = c.tolerance_kw
            e.update({
                "state": c.state, "tolerance_kw": tol,
                "tracking_rmse_kw": float(np.sqrt(np.mean(err**2))) if len(err) else None,
                "tracking_max_abs_kw": float(np.max(np.abs(err))) if len(err) else None,
                "intervals_within_tolerance": int(np.sum(np.abs(err) <= tol + 1e-9)),
                "intervals": int(len(err)),
                "requested_kwh": float(r.power_kw * len(w) * 0.25),
                "delivered_kwh": float(w["p_flex_kw"].sum() * 0.25),
                "baseline_kwh": float(np.sum(c.baseline_kw[: len(w)]) * 0.25),
                "comfort_during_kh": {rm: _below(w, rm) for rm in rooms},
                "comfort_after_kh": {rm: _below(df[after], rm) for rm in rooms},
                "t_dhw_min_during_c": float(w["t_dhw_c"].min()) if len(w) else None,
                "t_dhw_during_boost_c": _boost(w),
                "end_states": _end_states(df, r.end_utc, rooms),
                "import_peak_after_kw": float(df[after]["p_gtb_kw"].max()) if after.any()
                else None,
                "baseline_import_peak_after_kw": _peak_after(c.baseline_kw[len(w):],
                                                             df[after]["p_fix_kw"]),
            })
            lost = {rm: e["comfort_during_kh"][rm] + e["comfort_after_kh"][rm] for rm in rooms}
            if reference is not None:
                rs = pd.DatetimeIndex(reference["start_utc"])
                span = (rs >= r.start_utc) & (rs < r.end_utc + rebound)
                aft = (rs >= r.end_utc) & (rs < r.end_utc + rebound)
                lost = {rm: lost[rm] - _below(reference[span], rm) for rm in rooms}
                e["comfort_lost_vs_without_kh"] = lost
                e["import_after_kwh"] = float(df[after]["p_gtb_kw"].sum() * 0.25)
                e["import_after_without_kwh"] = float(reference[aft]["p_gtb_kw"].sum() * 0.25)
                e["import_peak_after_without_kw"] = (float(reference[aft]["p_gtb_kw"].max())
                                                     if aft.any() else None)
            comfort = max(lost.values())
            e["delivered_within_tolerance"] = bool(len(err)) and bool(np.all(np.abs(err)
                                                                            <= tol + 1e-9))
            e["comfort_kept"] = comfort <= COMFORT_KEPT_KH
            reports = [m for m in agent.service.outbox if getattr(m, "type", "") ==
                       "FlexDeliveryReport" and m.request_id == log.request_id]
            if reports:
                e["delivery_summary"] = reports[-1].summary.model_dump()
        out.append(e)
    return out


def _peak_after(baseline_kw: np.ndarray, p_fix_kw: pd.Series) -> float:
    """The committed baseline's import peak after the window (the run may end inside it)."""
    fix = p_fix_kw.to_numpy(float)
    n = min(len(baseline_kw), len(fix))
    return float(np.max(baseline_kw[:n] + fix[:n], initial=0.0))


def _below(df: pd.DataFrame, room: str) -> float:
    if df.empty:
        return 0.0
    return float(np.sum(np.maximum(df[f"t_room_lo_c.{room}"] - df[f"t_room_c.{room}"], 0.0))
                 * 0.25)


def _boost(w: pd.DataFrame) -> dict | None:
    boost = w[w["t_dhw_lo_c"] >= 59.0]
    if boost.empty:
        return None
    return {"min_c": float(boost["t_dhw_c"].min()), "max_c": float(boost["t_dhw_c"].max()),
            "steps": int(len(boost))}


def _end_states(df: pd.DataFrame, end: datetime, rooms: list[str]) -> dict | None:
    starts = pd.DatetimeIndex(df["start_utc"])
    last = df[starts < end]
    if last.empty:
        return None
    row = last.iloc[-1]
    return {"t_room_above_lo_k": {r: float(row[f"t_room_c.{r}"] - row[f"t_room_lo_c.{r}"])
                                  for r in rooms},
            "t_dhw_c": float(row["t_dhw_c"]), "t_dhw_above_lo_k": float(row["t_dhw_c"]
                                                                         - row["t_dhw_lo_c"]),
            "soc_bat_pct": float(row["soc_bat_pct"]), "soc_ev_pct": float(row["soc_ev_pct"])}


def flex_summary(entries: list[dict]) -> dict:
    """Counts over the requests of a run: answers as the envelope predicted, accepted, and the
    share of accepted ones delivered within tolerance with comfort kept."""
    acc = [e for e in entries if e["decision"] == "ACCEPTED"]
    done = [e for e in acc if e.get("state") in ("SUCCEEDED", "PARTIALLY_SUCCEEDED", "ABORTED")]
    good = [e for e in done if e.get("delivered_within_tolerance") and e.get("comfort_kept")]
    judged = [e for e in entries if e.get("as_expected") is not None]
    by_envelope = [e for e in entries if e["reason_code"] in ("OUTSIDE_ENVELOPE", "POWER_LIMIT")]
    checked = [e for e in by_envelope if e.get("verification_feasible") is not None]
    under = [e for e in checked if e["verification_feasible"]]
    lost = [max(e["comfort_lost_vs_without_kh"].values()) for e in done
            if e.get("comfort_lost_vs_without_kh")]
    return {"requests": len(entries), "accepted": len(acc), "finished": len(done),
            "delivered_ok": len(good),
            "delivered_ok_share": (len(good) / len(done)) if done else None,
            # accepted and finished, but not delivered within tolerance with comfort kept
            "over_promised": len(done) - len(good),
            "over_promise_rate": ((len(done) - len(good)) / len(done)) if done else None,
            "under_delivered": sum(not e.get("delivered_within_tolerance") for e in done),
            "delivered_at_comfort_cost": sum(not e.get("comfort_kept") for e in done),
            "comfort_cost_kh": float(sum(max(v, 0.0) for v in lost)),
            # rejected by the envelope, though the verification solve finds them feasible
            "rejected_by_envelope": len(by_envelope), "under_promised": len(under),
            "under_promise_rate": (len(under) / len(checked)) if checked else None,
            "as_expected": sum(bool(e["as_expected"]) for e in judged), "judged": len(judged)}
