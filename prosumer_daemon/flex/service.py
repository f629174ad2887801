"""DSO requests: validation, lifecycle, tracking windows and settlement (DESIGN §5). Pure state.

Validation order (issue 4): schema (``parse_message``) → idempotency by (request_id, revision) →
envelope known and not expired → 15-min alignment, horizon and minimum lead time → power within
the limits → τe − τs ≤ f(τs, P) → no overlap with an accepted request → re-verification by an MPC
solve with the request as a hard constraint (a callback, so this module stays free of solvers).

Lifecycle of an accepted request: SCHEDULED → STARTED → SUCCEEDED / PARTIALLY_SUCCEEDED (measured
inside the tolerance on all / some intervals) or ABORTED (the building stopped tracking, e.g. a
fallback) or REVOKED (by the DSO). After the window plus the rebound horizon a FlexDeliveryReport
settles it per 15 min against the baseline committed at acceptance. A higher revision replaces an
earlier one after passing the same checks; nothing accepted is dropped by a bad message.

Persistence: :meth:`FlexService.snapshot` is a JSON-able document (version 1) of the answered
requests, the commitments and the highest envelope sequence; :meth:`FlexService.restore` validates
one through the message models and replaces the state, or raises InputError naming the entry and
changes nothing. Envelopes and the outbox are not kept (the next cycle publishes a fresh envelope,
numbered above the restored sequence). :meth:`FlexService.prune` drops settled commitments and old
answers so the state stays bounded.
"""

from __future__ import annotations

import json
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, NonNegativeInt, ValidationError

from prosumer_daemon.domain.params import FlexParams
from prosumer_daemon.domain.timegrid import QUARTER_HOUR, iso_utc
from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.bands import band, duration_steps
from prosumer_daemon.flex.envelope import Envelope
from prosumer_daemon.flex.messages import (
    MAX_STEPS,
    ActivationState,
    FlexActivationStatus,
    FlexDeliveryReport,
    FlexRequest,
    FlexRequestResponse,
    FlexRequestRevocation,
    UtcDatetime,
    cut_reason,
)
from prosumer_daemon.flex.wire import parse_message

TOL_KW = 1e-6  # slack on band edges for powers rounded in JSON
MARGIN_MEMORY = 20  # settled requests the learned energy margin looks back on
MARGIN_MAX = 0.6
SNAPSHOT_VERSION = 1
S = ActivationState
ACTIVE = (S.SCHEDULED, S.STARTED)  # a commitment still to be delivered
SETTLED = (S.SUCCEEDED, S.PARTIALLY_SUCCEEDED, S.ABORTED)  # ended by its delivery
FINISHED = (*SETTLED, S.REVOKED)

# verify(window_start, window_end, power_kw, tolerance_kw, kind) -> None if the building can
# hold it, else a human reason (LOCAL_CONSTRAINT); kind: FlexRequest.kind
Verifier = Callable[[datetime, datetime, float, float, str], str | None]


@dataclass
class Commitment:
    """An accepted request and what happened to it."""

    request: FlexRequest
    tolerance_kw: float
    committed_kw: np.ndarray  # committed per 15 min over window + rebound (state: baseline_kw)
    envelope_id: uuid.UUID
    state: ActivationState = S.SCHEDULED
    measured: dict[datetime, float] = field(default_factory=dict)
    reported: bool = False
    abort_reason: str = ""
    ci_g_per_kwh: np.ndarray | None = None  # planned carbon intensity over window + rebound

    @property
    def start(self) -> datetime:
        return self.request.window_start

    @property
    def end(self) -> datetime:
        return self.request.window_end

    @property
    def key(self) -> uuid.UUID:
        return self.request.request_id


class FlexService:
    """Holds the latest envelopes and the requests of one site; returns messages to send."""

    def __init__(self, site_id: str, flex: FlexParams, verify: Verifier | None = None,
                 keep_envelopes: int = 8):
        self.site_id = site_id
        self.flex = flex
        self.verify = verify
        self.envelopes: list[Envelope] = []
        self.keep = keep_envelopes
        self.responses: dict[tuple[uuid.UUID, int], tuple[FlexRequest, FlexRequestResponse]] = {}
        self.commitments: dict[uuid.UUID, Commitment] = {}
        self.outbox: list = []
        self._sequence_floor = 0  # highest envelope sequence published or restored
        # the share of the envelope's energy room kept back: the site's prior, raised by the
        # measured shortfalls of settled requests (see ``learn_margin``)
        self.energy_margin_rel = flex.energy_margin_rel
        self.shortfalls: deque[float] = deque(maxlen=MARGIN_MEMORY)

    # --- envelopes -----------------------------------------------------------------------------
    def publish(self, env: Envelope) -> None:
        self.envelopes.append(env)
        del self.envelopes[: -self.keep]
        self._sequence_floor = max(self._sequence_floor, env.message.sequence)

    @property
    def latest(self) -> Envelope | None:
        return self.envelopes[-1] if self.envelopes else None

    def next_sequence(self) -> int:
        """Above every sequence published so far, including those before a restore."""
        latest = self.latest.message.sequence if self.latest else 0
        return max(latest, self._sequence_floor) + 1

    # --- requests --------------------------------------------------------------------------------
    def _reply(self, req: FlexRequest, now: datetime, result: str, code: str | None = None,
               reason: str = "", env: Envelope | None = None, feasible: dict | None = None,
               committed: np.ndarray | None = None, store: bool = True) -> FlexRequestResponse:
        resp = FlexRequestResponse(
            sent_at=now, site_id=self.site_id, request_id=req.request_id, revision=req.revision,
            result=result, reason_code=code, reason=cut_reason(reason),
            envelope_id=env.id if env else None,
            envelope_sequence=env.message.sequence if env else None, feasible=feasible,
            committed_baseline_kw=None if committed is None else [float(v) for v in committed])
        if store:
            self.responses[(req.request_id, req.revision)] = (req, resp)
        self.outbox.append(resp)
        return resp

    def _feasible(self, env: Envelope, i: int, n_steps: int, power: float) -> dict:
        steps = duration_steps(env.bands, i, power, tol_kw=TOL_KW)
        want = max(1, min(n_steps, len(env.bands.bands[i]) if i < env.n else 1))
        b = band(env.bands, i, want) if i < env.n and env.bands.bands[i] else None
        out = {"start": env.t0_utc + i * QUARTER_HOUR, "max_duration_steps": steps,
               "max_duration_h": steps * 0.25}
        if b is not None:
            out.update(band_steps=want, power_lo_kw=b[0], power_hi_kw=b[1])
        return out

    def handle(self, raw, now: datetime) -> FlexRequestResponse | FlexActivationStatus | None:
        """Handle one raw message from the DSO. A malformed one is answered MALFORMED when it
        names a request, else raises InputError with the reason (the channel files it aside)."""
        try:
            msg = parse_message(raw)
        except InputError as err:
            rid = _request_id_of(raw)
            if rid is None:
                raise
            return self._reply(_stub(rid, self.site_id, now), now, "REJECTED", "MALFORMED",
                               str(err)[:2000], store=False)
        if isinstance(msg, FlexRequest):
            return self.request(msg, now)
        if isinstance(msg, FlexRequestRevocation):
            return self.revoke(msg, now)
        raise InputError(f"{msg.type} is not a message the building accepts from the DSO")

    def request(self, req: FlexRequest, now: datetime) -> FlexRequestResponse:
        if req.site_id != self.site_id:
            return self._reply(req, now, "REJECTED", "WRONG_SITE",
                               f"request for site {req.site_id!r}; this is {self.site_id!r}",
                               store=(req.request_id, req.revision) not in self.responses)
        newest = max((r for (i, r) in self.responses if i == req.request_id), default=0)
        if req.revision < newest:  # a replay of an older revision: what is in force is newer
            c = self.commitments.get(req.request_id)
            held = (f"; revision {c.request.revision} in force ({c.request.power_kw:g} kW)"
                    if c is not None and c.state in ACTIVE else "")
            return self._reply(req, now, "REJECTED", "SUPERSEDED",
                               f"revision {req.revision} is superseded by revision {newest}"
                               + held, store=False)
        known = self.responses.get((req.request_id, req.revision))
        if known is not None:
            prev, resp = known
            if _same(prev, req):
                self.outbox.append(resp)
                return resp  # idempotent repeat
            return FlexRequestResponse(
                sent_at=now, site_id=self.site_id, request_id=req.request_id,
                revision=req.revision, result="REJECTED", reason_code="DUPLICATE_CONFLICT",
                reason=f"revision {req.revision} was already received with other content")
        env = self._envelope_for(req)
        if env is None:
            return self._reply(req, now, "REJECTED", "ENVELOPE_UNKNOWN",
                               "no envelope published" if not self.envelopes else
                               f"envelope {req.envelope_id} is not known")
        if now > env.valid_until:
            return self._reply(req, now, "REJECTED", "ENVELOPE_EXPIRED",
                               f"envelope {env.id} expired at {env.valid_until.isoformat()}",
                               env)
        i, j = env.index_of(req.window_start), env.index_of(req.window_end)
        if _off_grid(req.window_start) or _off_grid(req.window_end):
            return self._reply(req, now, "REJECTED", "NOT_ALIGNED",
                               "window start and end must be on the quarter hour", env)
        if i is None or j is None or j <= i:
            return self._reply(req, now, "REJECTED", "OUTSIDE_HORIZON",
                               f"the window must lie within {env.t0_utc.isoformat()} … "
                               f"{(env.t0_utc + env.n * QUARTER_HOUR).isoformat()}", env)
        lead = timedelta(minutes=self.flex.min_lead_time_min)
        if req.window_start < now + lead:
            return self._reply(req, now, "REJECTED", "LEAD_TIME_TOO_SHORT",
                               f"window starts {req.window_start.isoformat()}; the earliest is "
                               f"{(now + lead).isoformat()}", env)
        p, n_steps = req.power_kw, j - i
        limit = req.kind != "POWER"  # a grid cap: the envelope (a power target's) does not
        lo, hi = env.p_min_kw[i:j], env.p_max_kw[i:j]  # apply; the verification solve decides
        if not limit and (np.any(p < lo - TOL_KW) or np.any(p > hi + TOL_KW)):
            return self._reply(req, now, "REJECTED", "POWER_LIMIT",
                               f"{p:g} kW is outside the power limits "
                               f"[{lo.max():.2f}, {hi.min():.2f}] kW over the window", env,
                               self._feasible(env, i, n_steps, p))
        f = None if limit else duration_steps(env.bands, i, p, tol_kw=TOL_KW)
        if f is not None and n_steps > f:
            return self._reply(req, now, "REJECTED", "OUTSIDE_ENVELOPE",
                               f"{p:g} kW can be held {f * 0.25:g} h from "
                               f"{req.window_start.isoformat()}; {n_steps * 0.25:g} h asked", env,
                               self._feasible(env, i, n_steps, p))
        for c in self.commitments.values():
            # an import cap and an export cap may share a window (an operating envelope)
            caps_both_ways = limit and {c.request.kind, req.kind} == {"IMPORT_LIMIT",
                                                                      "EXPORT_LIMIT"}
            if (c.key != req.request_id and c.state in ACTIVE and not caps_both_ways
                    and req.window_start < c.end and c.start < req.window_end):
                return self._reply(req, now, "REJECTED", "OVERLAPS_ACTIVE_REQUEST",
                                   f"overlaps request {c.key} ({c.start.isoformat()} … "
                                   f"{c.end.isoformat()})", env)
        tol = req.tolerance_kw if req.tolerance_kw is not None else self.flex.tolerance_kw
        if self.verify is not None:
            problem = self.verify(req.window_start, req.window_end, p, tol, req.kind)
            if problem:
                return self._reply(req, now, "REJECTED", "LOCAL_CONSTRAINT", problem, env,
                                   None if limit else self._feasible(env, i, n_steps, p))
        rebound = int(round(self.flex.rebound_horizon_h * 4))
        k_end = min(j + rebound, env.n)
        # a limit is measured on the grid power, a target on the flexible sum
        committed = env.committed_grid_kw(i, k_end) if limit else env.committed_kw[i:k_end]
        ci = None if env.ci_g_per_kwh is None else env.ci_g_per_kwh[i:k_end].copy()
        self.commitments[req.request_id] = Commitment(req, tol, committed.copy(), env.id,
                                                      ci_g_per_kwh=ci)
        what = asked(req.kind, p, tol) + (f" (+ {tol:g} kW tolerance)" if limit else "")
        resp = self._reply(req, now, "ACCEPTED", None, f"accepted: {what}", env,
                           committed=committed)
        self._status(self.commitments[req.request_id], now, S.SCHEDULED)
        return resp

    def revoke(self, rev: FlexRequestRevocation, now: datetime
               ) -> FlexActivationStatus | FlexRequestResponse:
        """Revoke an accepted request. One that cannot be revoked is answered with what
        happened: its current status with ``ALREADY_REVOKED`` / ``ALREADY_FINISHED``, or, for a
        request the building never accepted, a rejection ``UNKNOWN_REQUEST``."""
        c = self.commitments.get(rev.request_id)
        if c is None:
            stub = _stub(rev.request_id, self.site_id, now).model_copy(
                update={"revision": rev.revision})
            return self._reply(stub, now, "REJECTED", "UNKNOWN_REQUEST",
                               f"request {rev.request_id} cannot be revoked: the building has "
                               "no accepted request with this id", store=False)
        if c.state not in ACTIVE:
            code = "ALREADY_REVOKED" if c.state == S.REVOKED else "ALREADY_FINISHED"
            st = FlexActivationStatus(
                sent_at=now, site_id=self.site_id, request_id=c.key, revision=c.request.revision,
                status=c.state, status_time=now, reason_code=code,
                reason=f"request {c.key} cannot be revoked: it is {c.state}")
            self.outbox.append(st)
            return st
        return self._status(c, now, S.REVOKED, rev.reason or "revoked by the DSO")

    def _envelope_for(self, req: FlexRequest) -> Envelope | None:
        if req.envelope_id is None:
            return self.latest
        return next((e for e in self.envelopes if e.id == req.envelope_id), None)

    # --- lifecycle -------------------------------------------------------------------------------
    def _status(self, c: Commitment, now: datetime, state: str, reason: str = ""
                ) -> FlexActivationStatus:
        c.state = state
        last = None
        if c.measured:
            t = max(c.measured)
            last = {"start": t, "target_kw": c.request.power_kw, "measured_kw": c.measured[t]}
        st = FlexActivationStatus(sent_at=now, site_id=self.site_id, request_id=c.key,
                                  revision=c.request.revision, status=state, status_time=now,
                                  reason=cut_reason(reason), last_interval=last)
        self.outbox.append(st)
        return st

    def windows(self) -> list[tuple[datetime, datetime, float, str, str]]:
        """The windows the MPC must track: (start, end, power or cap, request id, kind)."""
        return [(c.start, c.end, c.request.power_kw, str(c.key), c.request.kind)
                for c in self.commitments.values() if c.state in ACTIVE]

    def abort(self, now: datetime, reason: str) -> None:
        """The building stopped tracking (e.g. it fell back to local control)."""
        for c in self.commitments.values():
            if c.state == S.STARTED:
                self._status(c, now, S.ABORTED, reason)

    def record(self, start: datetime, p_flex_kw: float, now: datetime,
               p_grid_kw: float | None = None) -> None:
        """The measured aggregate power (and grid power, import > 0: what a limit request is
        measured on) of the quarter hour starting at ``start``."""
        for c in self.commitments.values():
            rebound_end = c.end + timedelta(hours=self.flex.rebound_horizon_h)
            if c.start <= start < rebound_end and c.state != S.REVOKED:
                v = p_flex_kw if c.request.kind == "POWER" else p_grid_kw
                if v is not None:
                    c.measured[start] = float(v)
        self.tick(now)

    def tick(self, now: datetime) -> None:
        for c in self.commitments.values():
            if c.state == S.SCHEDULED and now >= c.start:
                self._status(c, now, S.STARTED)
            if c.state == S.STARTED and now >= c.end:
                inside = [_deficiency_kw(c.request, v, c.tolerance_kw) <= TOL_KW
                          for t, v in c.measured.items() if c.start <= t < c.end]
                state = (S.SUCCEEDED if inside and all(inside) else
                         S.PARTIALLY_SUCCEEDED if any(inside) else S.ABORTED)
                self._status(c, now, state, "" if state != S.ABORTED else "no interval held")
            end = c.end + timedelta(hours=self.flex.rebound_horizon_h)
            if (not c.reported and c.state in SETTLED
                    and now >= end):
                report = self.delivery_report(c, now)
                self.outbox.append(report)
                c.reported = True
                self.learn_margin(report)

    def learn_margin(self, report: FlexDeliveryReport) -> None:
        """Raise the energy margin from a settled request: the energy it fell short (beyond the
        tolerance) as a share of the flexible energy it asked for. The margin is the largest
        share of the last ``MARGIN_MEMORY`` requests plus 5 points, never below the site's prior
        and at most ``MARGIN_MAX``; a building that delivers keeps its prior."""
        asked = abs(report.summary.requested_kwh)
        if asked < 1e-6:
            return
        self.shortfalls.append(report.summary.deficiency_kwh / asked)
        worst = max(self.shortfalls)
        learned = worst + 0.05 if worst > 0 else 0.0
        self.energy_margin_rel = min(MARGIN_MAX, max(self.flex.energy_margin_rel, learned))

    def delivery_report(self, c: Commitment, now: datetime) -> FlexDeliveryReport:
        tol = c.tolerance_kw
        n_win = int(round((c.end - c.start) / QUARTER_HOUR))
        intervals, rebound = [], []
        for k, base in enumerate(c.committed_kw):
            t = c.start + k * QUARTER_HOUR
            meas = c.measured.get(t)
            quality = "DIRECT_READ" if meas is not None else "MISSING"
            m = float(meas) if meas is not None else float(base)
            if k < n_win:
                intervals.append({"start": t, "baseline_kw": float(base),
                                  "requested_kw": _requested_kw(c.request, float(base)),
                                  "measured_kw": m, "delivered_kw": m - float(base),
                                  "deficiency_kw": _deficiency_kw(c.request, m, tol),
                                  "quality": quality})
            else:
                rebound.append({"start": t, "baseline_kw": float(base), "requested_kw": float(base),
                                "measured_kw": m, "delivered_kw": m - float(base),
                                "deficiency_kw": 0.0, "quality": quality})
        req_kwh = sum((x["requested_kw"] - x["baseline_kw"]) * 0.25 for x in intervals)
        del_kwh = sum(x["delivered_kw"] * 0.25 for x in intervals)
        summary = {
            "requested_kwh": req_kwh, "delivered_kwh": del_kwh,
            "deficiency_kwh": sum(x["deficiency_kw"] * 0.25 for x in intervals),
            "rebound_kwh": sum(max(x["delivered_kw"], 0.0) * 0.25 for x in rebound),
            "performance_ratio": (del_kwh / req_kwh) if abs(req_kwh) > 1e-9 else None,
            "emission_delta_kg": _emission_delta_kg(intervals + rebound, c.ci_g_per_kwh),
        }
        return FlexDeliveryReport(sent_at=now, site_id=self.site_id, request_id=c.key,
                                  revision=c.request.revision, envelope_id=c.envelope_id,
                                  resolution=QUARTER_HOUR, intervals=intervals,
                                  rebound_intervals=rebound, summary=summary)

    def drain(self) -> list:
        out, self.outbox = self.outbox, []
        return out

    # --- persistence -----------------------------------------------------------------------------
    def snapshot(self) -> dict:
        """The state a restarted daemon needs, as plain JSON data (times ISO 8601 UTC, ``Z``):
        every stored answer (request + response), every commitment and the highest envelope
        sequence published. Envelopes and the outbox are not included."""
        return {
            "version": SNAPSHOT_VERSION,
            "site_id": self.site_id,
            "sequence": self.next_sequence() - 1,
            "responses": [{"request": req.model_dump(mode="json"),
                           "response": resp.model_dump(mode="json")}
                          for req, resp in self.responses.values()],
            "commitments": [{
                "request": c.request.model_dump(mode="json"),
                "tolerance_kw": float(c.tolerance_kw),
                "baseline_kw": [float(v) for v in c.committed_kw],
                "envelope_id": str(c.envelope_id),
                "state": str(c.state),
                "measured": [[iso_utc(t), float(v)] for t, v in sorted(c.measured.items())],
                "reported": bool(c.reported),
                "abort_reason": c.abort_reason,
                "ci_g_per_kwh": (None if c.ci_g_per_kwh is None
                                 else [float(v) for v in c.ci_g_per_kwh]),
            } for c in self.commitments.values()],
        }

    def restore(self, doc: dict) -> None:
        """Replace the answers and commitments by those of a :meth:`snapshot` document.

        Everything is validated (strictly, through the message models) before anything changes;
        a problem raises InputError naming the entry and field, e.g.
        ``commitments[0].baseline_kw[2]: Input should be a valid number``. The envelope sequence
        only moves up: :meth:`next_sequence` continues above the document's ``sequence``."""
        responses, commitments, sequence = self._parse_snapshot(doc)
        self.responses, self.commitments = responses, commitments
        self._sequence_floor = max(self._sequence_floor, sequence)

    def _parse_snapshot(self, doc: Any) -> tuple[dict, dict, int]:
        if not isinstance(doc, dict):
            raise InputError(f"snapshot must be a JSON object, got {type(doc).__name__}")
        for key in ("version", "site_id"):
            if key not in doc:
                raise InputError(f"{key}: Field required (the snapshot has no {key!r})")
        version = doc["version"]
        if type(version) is not int or version != SNAPSHOT_VERSION:
            raise InputError(f"version: snapshot version {version!r} is not supported "
                             f"(expected {SNAPSHOT_VERSION})")
        if doc["site_id"] != self.site_id:
            raise InputError(f"site_id: snapshot is for site {doc['site_id']!r}; this is "
                             f"{self.site_id!r}")
        try:
            text = json.dumps(doc)
        except (TypeError, ValueError, RecursionError) as err:
            raise InputError(f"snapshot is not JSON data: {err}") from err
        try:
            snap = _Snapshot.model_validate_json(text, strict=True)
        except ValidationError as err:
            raise InputError(_describe(err)) from err

        responses: dict[tuple[uuid.UUID, int], tuple[FlexRequest, FlexRequestResponse]] = {}
        for k, entry in enumerate(snap.responses):
            where, req, resp = f"responses[{k}]", entry.request, entry.response
            if (resp.request_id, resp.revision) != (req.request_id, req.revision):
                raise InputError(f"{where}.response: answers {resp.request_id} revision "
                                 f"{resp.revision}, not the request's {req.request_id} revision "
                                 f"{req.revision}")
            if resp.site_id != self.site_id:
                raise InputError(f"{where}.response.site_id: {resp.site_id!r} is not "
                                 f"{self.site_id!r}")
            key = (req.request_id, req.revision)
            if key in responses:
                raise InputError(f"{where}: request {key[0]} revision {key[1]} appears twice")
            responses[key] = (req, resp)

        commitments: dict[uuid.UUID, Commitment] = {}
        for k, entry in enumerate(snap.commitments):
            where, req = f"commitments[{k}]", entry.request
            if req.site_id != self.site_id:
                raise InputError(f"{where}.request.site_id: {req.site_id!r} is not "
                                 f"{self.site_id!r}")
            if req.request_id in commitments:
                raise InputError(f"{where}: request {req.request_id} appears twice")
            known = responses.get((req.request_id, req.revision))
            if known is None or known[1].result != "ACCEPTED" or not _same(known[0], req):
                raise InputError(f"{where}.request: no ACCEPTED answer to request "
                                 f"{req.request_id} revision {req.revision} in responses")
            n_win = int(round((req.window_end - req.window_start) / QUARTER_HOUR))
            if len(entry.baseline_kw) < n_win:
                raise InputError(f"{where}.baseline_kw: {len(entry.baseline_kw)} values do not "
                                 f"cover the window of {n_win} quarter hours")
            measured: dict[datetime, float] = {}
            for m, (t, v) in enumerate(entry.measured):
                if t in measured:
                    raise InputError(f"{where}.measured[{m}]: {iso_utc(t)} appears twice")
                measured[t] = float(v)
            commitments[req.request_id] = Commitment(
                request=req, tolerance_kw=float(entry.tolerance_kw),
                committed_kw=np.array(entry.baseline_kw, dtype=float),
                envelope_id=entry.envelope_id, state=S(entry.state), measured=measured,
                reported=entry.reported, abort_reason=entry.abort_reason,
                ci_g_per_kwh=(None if entry.ci_g_per_kwh is None
                              else np.array(entry.ci_g_per_kwh, dtype=float)))
        return responses, commitments, snap.sequence

    def prune(self, now: datetime, keep_days: float = 7.0) -> int:
        """Forget what can no longer matter; returns the number of entries removed.

        A commitment goes once it is finished (SUCCEEDED, PARTIALLY_SUCCEEDED, ABORTED or
        REVOKED), reported if it needed a report (REVOKED needs none) and its window plus the
        rebound horizon ended more than ``keep_days`` before ``now``. An answer goes when its
        request's window ended (accepted) or it was sent (rejected) more than ``keep_days``
        before ``now``, unless its request id still has a commitment (so repeats stay
        idempotent and older revisions stay refused while the commitment lives)."""
        cutoff = now - timedelta(days=keep_days)
        rebound = timedelta(hours=self.flex.rebound_horizon_h)
        gone = [rid for rid, c in self.commitments.items()
                if c.state in FINISHED and (c.reported or c.state == S.REVOKED)
                and c.end + rebound < cutoff]
        for rid in gone:
            del self.commitments[rid]
        old = [key for key, (req, resp) in self.responses.items()
               if key[0] not in self.commitments
               and (req.window_end if resp.result == "ACCEPTED" else resp.sent_at) < cutoff]
        for key in old:
            del self.responses[key]
        return len(gone) + len(old)


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class _AnswerDoc(_Doc):
    request: FlexRequest
    response: FlexRequestResponse


class _CommitmentDoc(_Doc):
    request: FlexRequest
    tolerance_kw: float = Field(ge=0)
    baseline_kw: list[float] = Field(min_length=1, max_length=MAX_STEPS)
    envelope_id: uuid.UUID
    state: ActivationState
    measured: list[tuple[UtcDatetime, float]]
    reported: bool
    abort_reason: str
    ci_g_per_kwh: list[float] | None = Field(default=None, max_length=MAX_STEPS)  # optional


class _Snapshot(_Doc):
    """The snapshot document; every field is required."""

    version: Literal[1]
    site_id: str
    sequence: NonNegativeInt
    responses: list[_AnswerDoc]
    commitments: list[_CommitmentDoc]


def _describe(err: ValidationError, limit: int = 5) -> str:
    """``commitments[0].baseline_kw[2]: message (got value)`` per problem."""
    problems = err.errors(include_url=False)
    lines = []
    for e in problems[:limit]:
        loc = "".join(f"[{x}]" if isinstance(x, int) else f".{x}" for x in e["loc"]).lstrip(".")
        got = repr(e.get("input"))
        got = "" if e["type"] == "missing" else (
            f" (got {got})" if len(got) <= 80 else f" (got {got[:79]}…)")
        lines.append(f"{loc or 'snapshot'}: {e['msg']}{got}")
    if len(problems) > limit:
        lines.append(f"… and {len(problems) - limit} more")
    return "; ".join(lines)


def asked(kind: str, power_kw: float, tol_kw: float) -> str:
    """What a request of ``kind`` asks, in words: "hold P kW ± tol kW" or "keep the grid
    import (export) at most P kW"."""
    if kind == "POWER":
        return f"hold {power_kw:g} kW ± {tol_kw:g} kW"
    way = "import" if kind == "IMPORT_LIMIT" else "export"
    return f"keep the grid {way} at most {power_kw:g} kW"


def _requested_kw(req: FlexRequest, baseline_kw: float) -> float:
    """What the request asks of one interval: the target, or for a grid cap the committed grid
    power brought within the cap (the baseline where it already is)."""
    if req.kind == "IMPORT_LIMIT":
        return min(baseline_kw, req.power_kw)
    if req.kind == "EXPORT_LIMIT":
        return max(baseline_kw, -req.power_kw)
    return req.power_kw


def _deficiency_kw(req: FlexRequest, measured_kw: float, tol_kw: float) -> float:
    """How far one interval's measured power (flexible sum, or grid power for a cap) is beyond
    the tolerance: |P − target| − tol, or the import / export above cap + tol; ≥ 0."""
    if req.kind == "IMPORT_LIMIT":
        return max(0.0, measured_kw - req.power_kw - tol_kw)
    if req.kind == "EXPORT_LIMIT":
        return max(0.0, -measured_kw - req.power_kw - tol_kw)
    return max(0.0, abs(req.power_kw - measured_kw) - tol_kw)


def _emission_delta_kg(rows: list[dict], ci: np.ndarray | None) -> float | None:
    """Σ (measured − baseline)·Δt·CI over window and rebound [kg]: what delivering (and
    rebounding) cost in emissions against the committed baseline, at the planned carbon
    intensity; positive means the request made the building emit more. It counts a change of
    flexible power as a change of import (an approximation where the building exports)."""
    if ci is None or len(ci) < len(rows) or not np.all(np.isfinite(ci[: len(rows)])):
        return None
    return float(sum(r["delivered_kw"] * 0.25 * float(ci[k]) for k, r in enumerate(rows))
                 / 1000.0)




def _off_grid(t: datetime) -> bool:
    return bool(t.minute % 15 or t.second or t.microsecond)


def _same(a: FlexRequest, b: FlexRequest) -> bool:
    skip = {"message_id", "sent_at"}
    return a.model_dump(exclude=skip) == b.model_dump(exclude=skip)


def _request_id_of(raw) -> uuid.UUID | None:
    """The request id of a malformed request, if one can be read, to answer MALFORMED."""
    import json

    try:
        data = raw if isinstance(raw, dict) else json.loads(raw)
        return uuid.UUID(str(data["request_id"])) if data.get("type") == "FlexRequest" else None
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError):
        return None  # RecursionError: deeply nested JSON ("[[[[…"), already refused by parse


def _stub(rid: uuid.UUID, site_id: str, now: datetime) -> FlexRequest:
    """A placeholder request to answer a malformed one (revision 1, empty window)."""
    return FlexRequest.model_construct(request_id=rid, revision=1, site_id=site_id,
                                       window_start=now, window_end=now + QUARTER_HOUR,
                                       power_kw=0.0, sent_at=now)
