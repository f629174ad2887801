"""The paper's flexibility experiment in the virtual testbed: the production envelope phase
(``runtime.envelope_stage.FlexStage``) publishes every cycle's envelope over the ``FlexChannel``
port to ``EmulatedDso``, which sends scripted or random requests at their send time and logs the
answers; the stage validates them against the envelope and re-verifies them (``flex.agent``);
delivery is measured on the twin and summarised here (``flex_kpis``, ``flex_summary``). No IO."""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np
import pandas as pd

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.flex.bands import Bands, duration_steps
from prosumer_daemon.flex.service import SETTLED, FlexService
from prosumer_daemon.ports import Incoming
from prosumer_daemon.simulation.dso_emulator import sample_boundary, sample_request

# a delivered request "kept comfort" if no room lost more than this during its window + rebound
COMFORT_KEPT_KH = 0.1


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


class EmulatedDso:
    """The DSO of the flexibility experiment as a ``FlexChannel`` in process: it reads each
    published envelope, sends its scripted requests at their send time and, with ``random_dso``,
    samples one request every ``every_h`` from the current envelope (``dso_emulator``); it logs
    every answer (``logs``) and keeps the lifecycle messages (``received``). ``checker(start,
    end, p)``: for a request the envelope rejected, could the building have held it (the
    under-promise check; ``FlexAgent.feasible_hard``)."""

    def __init__(self, site_id: str, requests=(), random_dso: RandomDso | None = None,
                 checker: Callable[[datetime, datetime, float], bool] | None = None):
        self.site_id = site_id
        self.random_dso, self.checker = random_dso, checker
        self._pending = sorted(requests, key=lambda r: r.sent_utc)
        self._rng = np.random.default_rng(random_dso.seed if random_dso else 0)
        self._next_random: datetime | None = None
        self._random_sent = 0
        self.envelope: dict | None = None
        self._bands: Bands | None = None
        self.logs: list[RequestLog] = []
        self._by_source: dict[str, RequestLog] = {}
        self.received: list[dict] = []
        self._batch: list[RequestLog] = []

    def publish(self, message: dict) -> None:
        if message.get("type") == "FlexEnvelope":
            self.envelope = message
            self._bands = Bands.from_lists([[tuple(b) for b in row] for row in message["bands"]],
                                           [s["dt_h"] for s in message["steps"]])
        else:
            self.received.append(message)

    def _now(self) -> datetime:
        return datetime.fromisoformat(self.envelope["valid_from"].replace("Z", "+00:00"))

    def _busy(self, now: datetime) -> list[tuple[datetime, datetime]]:
        return [(log.request.start_utc, log.request.end_utc) for log in self.logs
                if log.decision == "ACCEPTED" and log.request.end_utc > now]

    def _sample_random(self, now: datetime) -> None:
        d = self.random_dso
        if d is None or self._random_sent >= d.count:
            return
        if self._next_random is None:
            self._next_random = now
        if now < self._next_random:
            return
        if d.boundary:
            p = sample_boundary(self.envelope, self._bands, self._rng, now,
                                busy=self._busy(now))
        else:
            inside = self._rng.random() < d.inside_share
            p = sample_request(self.envelope, self._bands, self._rng, now, inside=inside,
                               busy=self._busy(now))
        self._next_random = now + timedelta(hours=d.every_h)
        if p is None:
            return
        self._random_sent += 1
        m = p.message
        self._pending.insert(0, SampledRequest(
            datetime.fromisoformat(m["window_start"]), datetime.fromisoformat(m["window_end"]),
            m["power_kw"], now, None, p.expect))

    def receive(self) -> list[Incoming]:
        if self.envelope is None:
            return []
        now = self._now()
        self._sample_random(now)
        out, self._batch = [], []
        while self._pending and self._pending[0].sent_utc <= now:
            r = self._pending.pop(0)
            log = RequestLog(request=r, request_id=uuid.uuid4(),
                             expect=getattr(r, "expect", None))
            k = (r.start_utc - now) / QUARTER_HOUR
            if abs(k - round(k)) < 1e-9 and 0 <= round(k) < len(self.envelope["steps"]):
                log.envelope_duration_h = duration_steps(self._bands, int(round(k)),
                                                         r.power_kw) * 0.25
            msg = {"type": "FlexRequest", "schema_version": "1.0",
                   "sent_at": r.sent_utc.isoformat(), "site_id": self.site_id,
                   "request_id": str(log.request_id), "revision": 1,
                   "envelope_id": self.envelope["envelope_id"],
                   "window_start": r.start_utc.isoformat(), "window_end": r.end_utc.isoformat(),
                   "power_kw": r.power_kw}
            if r.tolerance_kw is not None:
                msg["tolerance_kw"] = r.tolerance_kw
            source = f"emulated-dso/{log.request_id}"
            self._by_source[source] = log
            self.logs.append(log)
            self._batch.append(log)
            out.append(Incoming(source, json.dumps(msg).encode(), now))
        return out

    def reply(self, incoming: Incoming, message: dict) -> None:
        log = self._by_source.get(incoming.source)
        if log is None or message.get("type") != "FlexRequestResponse":
            self.received.append(message)
            return
        log.decision, log.reason = message["result"], message.get("reason", "")
        log.reason_code = message.get("reason_code")
        r = log.request
        if log.reason_code in ("OUTSIDE_ENVELOPE", "POWER_LIMIT") and self.checker is not None:
            # the request held hard (the envelope is for the exact power, the tolerance is
            # the delivery's): could the building have done it, comfort kept?
            log.verification_feasible = self.checker(r.start_utc, r.end_utc, r.power_kw)

    def timings(self, response_s: list[float]) -> None:
        """The stage's request → plan times of this cycle's acceptances, in order."""
        accepted = [log for log in self._batch if log.decision == "ACCEPTED"]
        for log, t in zip(accepted, response_s, strict=False):
            log.response_s = t
        self._batch = []


def flex_kpis(dso: EmulatedDso, service: FlexService, site: SiteParams, df: pd.DataFrame,
              rooms: list[str], reference: pd.DataFrame | None = None) -> list[dict]:
    """Per request: decision, tracking error, energies, comfort during/after, end states.

    With ``reference`` (the same controller's run without requests, on identical inputs) the
    comfort lost and the import after the window are also given relative to it — what the
    request changed, not what the week did anyway (e.g. room 273's window openings)."""
    out = []
    starts = pd.DatetimeIndex(df["start_utc"])
    rebound = timedelta(hours=site.flex.rebound_horizon_h)
    for log in dso.logs:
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
        c = service.commitments.get(log.request_id)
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
                "baseline_kwh": float(np.sum(c.committed_kw[: len(w)]) * 0.25),
                "comfort_during_kh": {rm: _below(w, rm) for rm in rooms},
                "comfort_after_kh": {rm: _below(df[after], rm) for rm in rooms},
                "t_dhw_min_during_c": float(w["t_dhw_c"].min()) if len(w) else None,
                "t_dhw_during_boost_c": _boost(w),
                "end_states": _end_states(df, r.end_utc, rooms),
                "import_peak_after_kw": float(df[after]["p_gtb_kw"].max()) if after.any()
                else None,
                "baseline_import_peak_after_kw": _peak_after(c.committed_kw[len(w):],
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
            reports = [m for m in dso.received if m.get("type") == "FlexDeliveryReport"
                       and m.get("request_id") == str(log.request_id)]
            if reports:
                e["delivery_summary"] = reports[-1]["summary"]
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
    done = [e for e in acc if e.get("state") in SETTLED]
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
