"""The fallback ladder of DESIGN §6 as a small state machine.

Levels, best first: ``mpc`` (this cycle's plan) → ``previous_plan`` (the previous plan's step
covering now, while its lease is valid) → ``rules`` (the rule-based baseline controller) →
``release`` (stop writing supervisor setpoints: the heartbeat stops, the lease runs out and the
PLC's own watchdog takes over with its local control). Unreachable devices mean ``release``
whatever else worked, since nothing can be written.

``FallbackLadder.step(CycleHealth)`` picks the level for one cycle; ``decide`` picks it without
remembering and ``commit`` records a level found later in the cycle (a write the devices refused
turns an ``mpc`` cycle into ``release``), so a cycle logs at most one transition. A change of
level is logged once (structlog ``event="fallback"``, ``from_level``, ``to_level``, ``reason``;
warning when degrading, info when recovering), never while the level stays the same.
Touches: structlog only.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import structlog


class Level(StrEnum):
    """A rung of the ladder; ``rank`` 0 is the best."""

    MPC = "mpc"
    PREVIOUS_PLAN = "previous_plan"
    RULES = "rules"
    RELEASE = "release"

    @property
    def rank(self) -> int:
        return list(Level).index(self)


@dataclass(frozen=True)
class CycleHealth:
    """What worked in this cycle. ``detail``: free text for the log (e.g. "solver timeout")."""

    mpc_ok: bool
    previous_plan_valid: bool
    rules_ok: bool
    devices_reachable: bool = True
    detail: str = ""
    blind: str = ""  # why the plant state is unknown (neither MPC nor rules ran): named first


@dataclass(frozen=True)
class Decision:
    """The chosen level; ``changed`` when it differs from the previous cycle's ``previous``."""

    level: Level
    previous: Level
    changed: bool
    reason: str

    @property
    def writes(self) -> bool:
        """Whether the write phase runs (everything except ``release``)."""
        return self.level is not Level.RELEASE


def choose(health: CycleHealth) -> tuple[Level, str]:
    """The level for ``health`` and why (pure; the ladder adds only the memory)."""
    if not health.devices_reachable:
        return Level.RELEASE, "devices unreachable"
    if health.blind:  # the cause, not the controllers that were never asked
        why = f"{health.blind}; neither MPC nor rules ran"
        if health.previous_plan_valid:
            return Level.PREVIOUS_PLAN, why
        return Level.RELEASE, f"{why}; no valid previous plan"
    failed = []
    for ok, level, what in ((health.mpc_ok, Level.MPC, "MPC plan failed"),
                            (health.previous_plan_valid, Level.PREVIOUS_PLAN,
                             "no valid previous plan"),
                            (health.rules_ok, Level.RULES, "rule-based controller failed")):
        if ok:
            return level, "; ".join(failed) if failed else "MPC plan ok"
        failed.append(what)
    return Level.RELEASE, "; ".join(failed)


class FallbackLadder:
    """Remembers the current level and logs each transition once (see the module docstring)."""

    def __init__(self, initial: Level = Level.MPC, logger=None):
        self.level = Level(initial)
        self._log = logger if logger is not None else structlog.get_logger("prosumer.fallback")

    def step(self, health: CycleHealth) -> Decision:
        """Choose this cycle's level; log only if it changed."""
        return self.commit(*self.decide(health))

    @staticmethod
    def decide(health: CycleHealth) -> tuple[Level, str]:
        """The level for ``health`` and why, with the detail (nothing remembered)."""
        level, reason = choose(health)
        if health.detail and level is not Level.MPC and health.detail != health.blind:
            reason = f"{reason} ({health.detail})"
        return level, reason

    def commit(self, level: Level, reason: str) -> Decision:
        """Make ``level`` this cycle's level; log only if it changed."""
        level = Level(level)
        old = self.level
        changed = level is not old
        if changed:
            log = self._log.info if level.rank < old.rank else self._log.warning
            if level is Level.MPC:
                reason = "recovered: MPC plan ok"
            log("fallback", from_level=old.value, to_level=level.value, reason=reason)
        self.level = level
        return Decision(level, old, changed, reason)
