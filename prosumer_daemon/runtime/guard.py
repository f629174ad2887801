"""The guard phase: first-step setpoints → logical PLC point values that are safe to write.

Pure (no IO, no clock): ``Guard.apply(setpoints, previous)`` returns a ``GuardResult`` with the
values and every change it made, with the reason. Per numeric point, in this order:

1. **finite** — NaN/inf is refused: the previous written value is kept, or (no previous value)
   the point's safe default (0 kW; the inverter's full power for ``p_pv_limit_kw``);
2. **limits** — clamped to ``limits[point] = (min, max)``;
3. **rate** — at most ``max_rate_per_cycle[point]`` away from the previous written value;
4. **deadband** — a change smaller than ``deadband[point]`` keeps the previous value, except
   that a target exactly on a limit (e.g. 0 kW = off) always goes through;
5. limits win over everything: a previous value outside the limits jumps into them.

Points (units in the names; signs of ``Setpoints``: battery/EV charge > 0): ``phi_sh_<room>_kw``
(thermal), ``p_sh_kw``, ``dhw_on`` (bool), ``p_dhw_kw``, ``p_bat_kw``, ``p_ev_kw``,
``p_pv_limit_kw`` (None in the setpoints = no limit = the point's max), ``heartbeat`` (uint32,
+1 per cycle, wraps) and ``valid_until_epoch_s`` (the lease, UTC seconds since 1970, int).
With limits for ``p_flex_target_kw`` (an inverter with a grid-target mode), inside an accepted
DSO window it carries the aggregate to hold and ``flex_target_enable`` is true; outside, 0 and
false; likewise with limits for ``p_import_cap_kw`` (an inverter with a grid-limit mode),
inside an accepted limit window ``p_import_cap_kw`` / ``p_export_cap_kw`` carry the caps (the
point's maximum where none) and ``grid_limit_enable`` is true;
``battery_self_consumption`` (when a device has it) carries the setpoints' flag. A
numeric point needs limits; one without gets its safe default and a report, except
``p_pv_limit_kw``, which is left out when it has no limits (a site without an inverter limit
point; a curtailment request is then reported as ignored). A room with limits
but missing from the setpoints gets its safe default too (so the PLC never keeps a stale value).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Setpoints
from prosumer_daemon.errors import ConfigError, InputError

HEARTBEAT_MOD = 2**32
#: optional BOOL points written when a device has them (``Guard.switches``)
SWITCHES = ("battery_self_consumption",)
Value = float | bool | int


@dataclass(frozen=True)
class GuardResult:
    """Point values to write and a human-readable line per change (``"<point>: <why>"``)."""

    values: dict[str, Value]
    adjustments: list[str] = field(default_factory=list)


def limits_from_site(site: SiteParams, p_pv_max_kw: float) -> dict[str, tuple[float, float]]:
    """Point limits from the site's device maxima (kW). ``p_pv_max_kw``: the inverter's rating."""
    sh = site.space_heating
    limits = {f"phi_sh_{r.name}_kw": (0.0, r.phi_max_kw if r.phi_max_kw is not None
                                      else sh.p_max_kw * sh.cop) for r in site.rooms}
    limits.update({
        "p_sh_kw": (0.0, sh.p_max_kw),
        "p_dhw_kw": (0.0, site.dhw.p_max_kw),
        "p_bat_kw": (-site.battery.p_ds_max_kw, site.battery.p_ch_max_kw),
        "p_ev_kw": (-site.ev.p_ds_max_kw, site.ev.p_ch_max_kw),
        "p_pv_limit_kw": (0.0, p_pv_max_kw),
    })
    return limits


def _fmt(v: float) -> str:
    return f"{v:.6g}"


class Guard:
    """Clamp, rate-limit, deadband and sanity-check setpoints (see the module docstring).

    ``limits``: point → (min, max), finite, min ≤ max; ``max_rate_per_cycle``: point → largest
    change per cycle (> 0); ``deadband``: point → smallest change worth writing (≥ 0);
    ``safe_defaults``: point → value used when no finite value is known (overrides the built-in
    defaults). ``step`` is the stateful convenience that remembers what it returned.
    """

    def __init__(self, limits: Mapping[str, tuple[float, float]],
                 max_rate_per_cycle: Mapping[str, float] | None = None,
                 deadband: Mapping[str, float] | None = None,
                 safe_defaults: Mapping[str, float] | None = None,
                 switches: frozenset[str] = frozenset()):
        self.switches = frozenset(switches)  # optional BOOL points the devices have
        problems = []
        for p, (lo, hi) in limits.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                problems.append((f"limits.{p}", f"need finite min <= max (got {lo}, {hi})"))
        for name, table, ok in (("max_rate_per_cycle", max_rate_per_cycle or {}, lambda v: v > 0),
                                ("deadband", deadband or {}, lambda v: v >= 0)):
            for p, v in table.items():
                if not (math.isfinite(v) and ok(v)):
                    problems.append((f"{name}.{p}", f"invalid value {v!r}"))
        for p, band in (deadband or {}).items():
            rate = (max_rate_per_cycle or {}).get(p)
            if rate is not None and band > rate:
                problems.append((f"deadband.{p}", f"{band} exceeds the rate limit {rate}: the "
                                 "point could never move"))
        if problems:
            raise ConfigError("invalid guard configuration: " + "; ".join(
                f"{w}: {m}" for w, m in problems), problems)
        self.limits = {p: (float(lo), float(hi)) for p, (lo, hi) in limits.items()}
        self.max_rate = dict(max_rate_per_cycle or {})
        self.deadband = dict(deadband or {})
        self._defaults = dict(safe_defaults or {})
        self.previous: dict[str, Value] | None = None

    def safe_default(self, point: str) -> float:
        """The value written when nothing better is known, inside the limits."""
        lo, hi = self.limits.get(point, (0.0, 0.0))
        d = self._defaults.get(point, hi if point == "p_pv_limit_kw" else 0.0)
        return min(max(float(d), lo), hi)

    def step(self, setpoints: Setpoints) -> GuardResult:
        """``apply`` against the values this guard returned last time, and remember the result."""
        result = self.apply(setpoints, self.previous)
        self.previous = dict(result.values)
        return result

    def apply(self, setpoints: Setpoints,
              previous: Mapping[str, Value] | None = None) -> GuardResult:
        """Guard ``setpoints`` against ``previous`` (the last written point values, or None)."""
        prev = dict(previous or {})
        notes: list[str] = []
        targets: dict[str, float | None] = {
            f"phi_sh_{room}_kw": v for room, v in setpoints.phi_sh_kw.items()}
        for p in self.limits:
            if p.startswith("phi_sh_") and p not in targets:
                notes.append(f"{p}: missing from the setpoints -> safe default")
                targets[p] = None
        targets.update(p_sh_kw=setpoints.p_sh_kw, p_dhw_kw=setpoints.p_dhw_kw,
                       p_bat_kw=setpoints.p_bat_kw, p_ev_kw=setpoints.p_ev_kw)
        pv = setpoints.p_pv_limit_kw
        if "p_pv_limit_kw" in self.limits:
            targets["p_pv_limit_kw"] = self.limits["p_pv_limit_kw"][1] if pv is None else pv
        elif pv is not None:
            notes.append("p_pv_limit_kw: no limits configured (no inverter limit point) -> "
                         "curtailment request ignored")

        values: dict[str, Value] = {}
        for point, target in targets.items():
            values[point] = self._one(point, target, prev.get(point), notes)
        values["dhw_on"] = bool(setpoints.dhw_on)
        if "p_flex_target_kw" in self.limits:  # the inverter's grid-target mode (DSO windows)
            target = setpoints.p_flex_target_kw
            lo, hi = self.limits["p_flex_target_kw"]
            if target is not None and not math.isfinite(target):
                notes.append(f"p_flex_target_kw: refused non-finite {target!r} -> mode off")
                target = None
            values["flex_target_enable"] = target is not None
            values["p_flex_target_kw"] = 0.0 if target is None else min(max(float(target), lo),
                                                                         hi)
        if "p_import_cap_kw" in self.limits:  # the inverter's grid-limit mode (limit windows)
            caps = {"p_import_cap_kw": setpoints.p_import_cap_kw,
                    "p_export_cap_kw": setpoints.p_export_cap_kw}
            for point, cap in caps.items():
                if cap is not None and not math.isfinite(cap):
                    notes.append(f"{point}: refused non-finite {cap!r} -> no cap")
                    caps[point] = None
            values["grid_limit_enable"] = any(v is not None for v in caps.values())
            for point, cap in caps.items():  # no cap: the point's maximum
                lo, hi = self.limits[point]
                values[point] = hi if cap is None else min(max(float(cap), lo), hi)
        if "battery_self_consumption" in self.switches:
            values["battery_self_consumption"] = bool(setpoints.battery_self_consumption)
        hb = prev.get("heartbeat")
        ok = isinstance(hb, int | float) and not isinstance(hb, bool) and math.isfinite(hb)
        values["heartbeat"] = (int(hb) + 1) % HEARTBEAT_MOD if ok else 1
        until = setpoints.valid_until_utc
        if until.utcoffset() is None:
            raise InputError("Setpoints.valid_until_utc must be timezone-aware (UTC)")
        values["valid_until_epoch_s"] = int(until.timestamp())
        return GuardResult(values, notes)

    def _one(self, point: str, target, previous, notes: list[str]) -> float:
        if point not in self.limits:
            d = self.safe_default(point)
            notes.append(f"{point}: no limits configured -> safe default {_fmt(d)}")
            return d
        lo, hi = self.limits[point]
        prev = None
        if isinstance(previous, int | float) and not isinstance(previous, bool):
            prev = float(previous) if math.isfinite(previous) else None
        if target is None:
            return self.safe_default(point)
        try:
            v = float(target)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            v = prev if prev is not None else self.safe_default(point)
            kind = "previous value" if prev is not None else "safe default"
            notes.append(f"{point}: refused non-finite {target!r} -> {kind} {_fmt(v)}")
        if v < lo or v > hi:
            c = min(max(v, lo), hi)
            notes.append(f"{point}: {_fmt(v)} outside [{_fmt(lo)}, {_fmt(hi)}] -> {_fmt(c)}")
            v = c
        if prev is None:
            return v
        rate = self.max_rate.get(point)
        if rate is not None and abs(v - prev) > rate:
            r = prev + math.copysign(rate, v - prev)
            notes.append(f"{point}: rate limit {_fmt(rate)}/cycle from {_fmt(prev)}: "
                         f"{_fmt(v)} -> {_fmt(r)}")
            v = r
        band = self.deadband.get(point, 0.0)
        on_limit = v in (lo, hi)
        if 0 < abs(v - prev) < band and not on_limit and lo <= prev <= hi:
            notes.append(f"{point}: change {_fmt(v - prev)} inside deadband {_fmt(band)} "
                         f"-> keeps {_fmt(prev)}")
            v = prev
        if v < lo or v > hi:  # a previous value outside the limits: limits win
            c = min(max(v, lo), hi)
            notes.append(f"{point}: previous {_fmt(prev)} outside [{_fmt(lo)}, {_fmt(hi)}] "
                         f"-> {_fmt(c)} (limits win over the rate limit)")
            v = c
        return v


def guard_for(site: SiteParams, point_maps) -> Guard:
    """The Guard with the site's device limits intersected with the point maps' min/max
    (``point_maps``: objects with ``points[name].min/.max``, e.g. ``adapters.points.PointMap``)."""
    pv_max = max((pm.points["p_pv_limit_kw"].max or 0.0 for pm in point_maps
                  if "p_pv_limit_kw" in pm.points), default=None)
    limits = limits_from_site(site, pv_max if pv_max is not None else 0.0)
    if pv_max is None:
        limits.pop("p_pv_limit_kw")
    if any("p_flex_target_kw" in pm.points for pm in point_maps):  # grid-target mode
        b, ev = site.battery, site.ev
        limits["p_flex_target_kw"] = (
            -(b.p_ds_max_kw + ev.p_ds_max_kw + (pv_max or 0.0)),
            site.space_heating.p_max_kw + site.dhw.p_max_kw + b.p_ch_max_kw + ev.p_ch_max_kw)
    if any("p_import_cap_kw" in pm.points for pm in point_maps):  # grid-limit mode
        limits["p_import_cap_kw"] = limits["p_export_cap_kw"] = (0.0, site.grid.big_m_kw)
    for pm in point_maps:
        for name, p in pm.points.items():
            if name in limits:
                lo, hi = limits[name]
                lo = lo if p.min is None else max(lo, p.min)
                hi = hi if p.max is None else min(hi, p.max)
                limits[name] = (lo, max(lo, hi))
    switches = frozenset(n for pm in point_maps for n in pm.points if n in SWITCHES)
    return Guard(limits, switches=switches)
