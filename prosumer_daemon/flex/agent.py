"""The DSO acceptance policy around an MPC (DESIGN §5): the envelope of each cycle and the
re-verification of each request, with its comfort check.

``FlexAgent.publish_envelope(state, forecasts, plan)`` computes this cycle's energy bounds and
envelope and registers it with the ``FlexService``; the service calls back ``_verify`` for every
request that passes the envelope check: one verification solve with the request **and every
request accepted so far** held hard within ``plan_tolerance_share`` of the tolerance, refused if
the building cannot hold them all or if a room (the tank) would lose more than
``MAX_ROOM_EXTRA_KH`` (``MAX_TANK_EXTRA_KH``) of planned comfort against the plan without it.
An accepted request's verification plan is the plan the next request is compared with and the
plan the cycle executes (``verified_plan``): no second solve. The energy bounds keep to the same
comfort allowance, so the envelope promises only what this check can accept. Pure: no IO, no
clock.
"""

from __future__ import annotations

import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.errors import SolveError
from prosumer_daemon.flex.envelope import Envelope, build_envelope
from prosumer_daemon.flex.service import FlexService, asked
from prosumer_daemon.optimization.envelope import EnvelopeProblems
from prosumer_daemon.optimization.mpc import MpcController, TrackingWindow

# a request may add at most this much planned comfort deficit over the horizon (K·h), compared with
# the plan without it: per room, and for the tank
MAX_ROOM_EXTRA_KH = 0.05  # half of what the experiment counts as comfort lost (0.1 K·h)
MAX_TANK_EXTRA_KH = 0.5
HARD_TOL_KW = 0.01  # "the request as a hard constraint" in the under-promise check
ENVELOPE_TIMES_KEEP = 10_000  # FlexAgent.envelope_s: the last envelope timings (≈ 100 days)


@dataclass
class FlexAgent:
    """Envelope export and request verification around an MpcController (module doc)."""

    site: SiteParams
    mpc: MpcController
    site_id: str = "site"
    service: FlexService = field(init=False)
    envelopes: int = 0
    envelope_s: deque[float] = field(
        default_factory=lambda: deque(maxlen=ENVELOPE_TIMES_KEEP))

    def __post_init__(self) -> None:
        self.service = FlexService(self.site_id, self.site.flex, verify=self._verify)
        self.verified_plan: Plan | None = None  # the last accepted request's verification plan
        #: ``time.perf_counter()`` of each acceptance of this cycle, in order
        self.accepted_at: list[float] = []
        self._problems: dict = {}
        self._state: PlantState | None = None
        self._fc: Forecasts | None = None
        self._plan: Plan | None = None

    def use_site(self, site: SiteParams) -> None:
        """A reloaded site: its bound problems are rebuilt at the next envelope (the service
        keeps the flex settings it started with)."""
        self.site, self._problems = site, {}

    def _bounds_problems(self) -> EnvelopeProblems:
        key = self.mpc.grid
        if key not in self._problems:
            self._problems = {key: EnvelopeProblems(
                self.site, key, comfort_allowance_kh=(MAX_ROOM_EXTRA_KH, MAX_TANK_EXTRA_KH))}
        return self._problems[key]

    def windows(self) -> list[TrackingWindow]:
        """The accepted windows in force, as the MPC tracks them."""
        return [TrackingWindow(s, e, p, rid, kind) for s, e, p, rid, kind in self.service.windows()]

    def sync_windows(self) -> None:
        self.mpc.set_windows(self.windows())

    def publish_envelope(self, state: PlantState, fc: Forecasts, plan: Plan) -> Envelope:
        """This cycle's envelope around ``plan`` (the requests of this cycle are verified
        against ``state``, ``fc`` and ``plan``)."""
        self._state, self._fc, self._plan = state, fc, plan
        self.verified_plan = None
        self.accepted_at = []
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

    def verification(self, start: datetime, end: datetime, p: float, tol: float,
                     kind: str = "POWER") -> tuple[str | None, Plan | None]:
        """The verification solve and its comfort check: (problem or None, plan)."""
        try:
            plan = self.mpc.verify(self._state, self._fc,
                                   TrackingWindow(start, end, p, kind=kind), tol,
                                   accepted=self.windows())
        except SolveError as err:
            return f"the building cannot {asked(kind, p, tol)}: {err}", None
        with_req, without = plan.deficit_kh(), self._plan.deficit_kh()
        for name, kh in with_req.items():
            extra = kh - without[name]
            limit = MAX_TANK_EXTRA_KH if name == "dhw" else MAX_ROOM_EXTRA_KH
            if extra > limit:
                what = "the tank" if name == "dhw" else f"room {name}"
                return f"{what} would lose {extra:.2f} K·h more comfort than without it", plan
        return None, plan

    def feasible_hard(self, start: datetime, end: datetime, p: float) -> bool:
        """Could the building hold exactly ``p`` (within ``HARD_TOL_KW``) with comfort kept?
        (the under-promise check of a request the envelope rejected)"""
        problem, _ = self.verification(start, end, p, HARD_TOL_KW)
        return problem is None

    def _verify(self, start: datetime, end: datetime, p: float, tol: float,
                kind: str = "POWER") -> str | None:
        """The FlexService's verification hook (module doc)."""
        problem, plan = self.verification(start, end, p,
                                          tol * self.site.flex.plan_tolerance_share, kind)
        if problem is None:
            self._plan = self.verified_plan = plan
            self.accepted_at.append(time.perf_counter())
        return problem
