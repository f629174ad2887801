"""The cycle's envelope phase (DESIGN §5): the ``FlexAgent``'s envelope published over a
``FlexChannel`` and the channel's requests answered (``flex.pump``).

``FlexStage(state, forecasts, plan, t0, publish)`` (the cycle's ``EnvelopeStage``):

1. with a ``historian``, the flexible power of the quarter hour before ``t0`` is metered (mean
   ``p_grid_kw`` − mean ``p_fix_kw``, the paper's P) and recorded for the requests being tracked
   or settled (no reading: the interval is settled as missing);
2. the envelope around ``plan`` is computed and published;
3. every received message is handled in arrival order; when a request was accepted, the MPC
   tracks every accepted window from now on and the plan returned is the last acceptance's
   verification plan (it holds them all);
4. with a ``state`` store the FlexService's requests and commitments are saved after every cycle
   and restored at start-up, so a restart keeps what was accepted; an unreadable document is set
   aside with a logged error and the stage starts empty. ``latest`` (optional) receives every
   envelope message.

Touches only its ports (channel, historian, state stores).
"""

from __future__ import annotations

import time
from datetime import datetime

import structlog

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.errors import InputError, StateUnreadable
from prosumer_daemon.flex.agent import FlexAgent
from prosumer_daemon.flex.messages import ActivationState
from prosumer_daemon.flex.pump import pump
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.ports import FlexChannel, Historian, StateStore

_TRACKING = (ActivationState.SCHEDULED, ActivationState.STARTED)


class FlexStage:
    """The envelope phase (module doc)."""

    def __init__(self, site: SiteParams, mpc: MpcController, channel: FlexChannel | None = None,
                 site_id: str = "site", *, historian: Historian | None = None,
                 state: StateStore | None = None, latest: StateStore | None = None,
                 logger=None):
        self.agent = FlexAgent(site, mpc, site_id=site_id)
        self.channel, self.historian = channel, historian
        self.state, self.latest = state, latest
        self.log = logger if logger is not None else structlog.get_logger("prosumer.flex")
        #: seconds from a request's arrival (the pump's start) to its accepted plan, per cycle
        self.response_s: list[float] = []
        self._save_failed = False
        if self.state is not None:
            self._restore()

    def _restore(self) -> None:
        try:
            doc = self.state.load()
            if doc is None:
                return
            try:
                self.agent.service.restore(doc)
            except (InputError, ValueError) as err:
                raise StateUnreadable(str(err)[:500], self.state.set_aside()) from err
        except StateUnreadable as err:
            self.log.error("flex_state_unreadable", set_aside=err.set_aside, error=str(err))
            return
        svc = self.agent.service
        self.agent.sync_windows()
        self.log.info("flex_state_restored", commitments=len(svc.commitments),
                      windows=len(svc.windows()))

    def _save(self, now: datetime) -> None:
        self.agent.service.prune(now)
        try:
            self.state.save(self.agent.service.snapshot())
        except OSError as err:  # the plan stands; the next cycle saves again (logged once)
            if not self._save_failed:
                self.log.warning("flex_state_save_failed", error=str(err)[:500])
            self._save_failed = True
            return
        if self._save_failed:
            self.log.info("flex_state_save_recovered")
        self._save_failed = False

    def _meter(self, t0_utc: datetime) -> None:
        """Record the metered flexible power of [t0 − 15 min, t0) while a request needs it."""
        svc = self.agent.service
        if not any(c.state in _TRACKING or (
                not c.reported and c.state != ActivationState.REVOKED)
                for c in svc.commitments.values()):
            return
        start = t0_utc - QUARTER_HOUR
        grid = self.historian.history("p_grid_kw", start, t0_utc)
        fix = self.historian.history("p_fix_kw", start, t0_utc)
        if grid and fix:
            p_grid = sum(v for _, v in grid) / len(grid)
            p_flex = p_grid - (sum(v for _, v in fix) / len(fix))
            svc.record(start, p_flex, t0_utc, p_grid_kw=p_grid)
        else:  # no meter reading: the interval is settled as MISSING
            svc.tick(t0_utc)

    def __call__(self, state, forecasts, plan, t0_utc: datetime, publish: bool):
        agent = self.agent
        if publish and self.historian is not None:
            self._meter(t0_utc)
        env = agent.publish_envelope(state, forecasts, plan)
        msg = env.message.model_dump(mode="json")
        if publish and self.channel is not None:
            self.channel.publish(msg)
            t = time.perf_counter()
            actions = pump(self.channel, agent.service, t0_utc)
            self.response_s = [a - t for a in agent.accepted_at]
            if any(a.detail == "ACCEPTED" for a in actions):
                # the last accepted request's verification plan holds every accepted window
                plan = agent.verified_plan or plan
        agent.sync_windows()
        if publish and self.latest is not None:
            self.latest.save(msg)
        if publish and self.state is not None:
            self._save(t0_utc)
        return plan, {"envelope_id": str(env.id), "sequence": msg.get("sequence"),
                      "valid_from": msg.get("valid_from"), "valid_until": msg.get("valid_until"),
                      "upper_kwh_end": float(env.upper_kwh[-1]),
                      "lower_kwh_end": float(env.lower_kwh[-1]),
                      "baseline_kwh_end": float(env.committed_cum_kwh[-1])}
