"""The soak test's pure parts (issue 6): a seeded fault schedule and the metrics over a run.

``make_schedule(n_cycles, seed)`` places faults of every class in ``FAULT_CLASSES`` on the cycle
axis: first one of each class (duration 1, in a seeded order, so even a short run shows every
class), then random faults with random durations until the run ends. Faults never overlap and
each is followed by at least one clean cycle, so a recovery can be attributed to one fault.
``fault_actions`` turns the schedule into the ``faults`` mapping of ``app.run_demo`` (cycle index
→ actions run before that cycle). ``soak_metrics`` computes the figures from per-cycle events.

Recovery of a fault: simulated seconds from its end (the start of the first cycle after it) to
the next cycle at level ``mpc``; 0 means the first cycle after the fault was back on the MPC.
``recovery_healthy_s`` is stricter: to the next cycle at ``mpc`` with every write verified, no
degraded signal and the audit row stored.
"""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

# fault class → (min, max) duration in cycles for the random part of the schedule
FAULT_CLASSES: dict[str, tuple[int, int]] = {
    "plc_kill": (1, 4),            # OPC UA server killed, restarted at the end
    "inverter_freeze": (1, 3),     # Modbus server frozen (accepts, never answers), thawed
    "signal_stale": (1, 3),        # one signal's newest rows older than max_age, no new writes
    "signal_missing": (1, 3),      # one signal has no row in the look-back, no new writes
    "signal_nan": (1, 3),          # one signal written as NaN (SQLite: NULL)
    "signal_out_of_range": (1, 3),  # one signal written far outside its min/max
    "signal_flatline": (1, 3),     # the tank temperature repeated beyond its flat-line limit
    "solver_failed": (1, 4),       # make_step raises SolverFailed
    "solver_timeout": (1, 4),      # make_step raises SolverTimeout
    "audit_disk_full": (1, 3),     # the audit store's append raises StorageError(disk_full)
    "audit_read_only": (1, 3),     # … StorageError(read_only)
    "historian_down": (1, 8),      # the daemon's historian connections fail (up to 2 h)
    "historian_slow": (1, 2),      # every historian query takes longer than the read deadline
    "net_latency": (1, 3),         # fault proxy: latency above the device time-out
    "net_reset": (1, 3),           # fault proxy: every connection reset
    "net_refuse": (1, 3),          # fault proxy: the port refuses connections
    "clock_jump": (1, 1),          # the cycle clock skips one slot (no cycle for it)
    "daemon_kill": (1, 1),         # the process dies mid write batch (PLC written, inverter
                                   # not) and a new one starts: the batch must be flagged
    "device_refuses_point": (1, 3),  # one device refuses writes to one setpoint (random point,
                                   # random reason): no heartbeat/lease may be written
}
DEVICES = ("plc", "inverter")  # the simulated servers behind a fault proxy
STATE_SIGNALS = ("t_room_c.272", "t_room_c.273", "t_room_c.274", "t_dhw_c", "soc_bat_pct",
                 "soc_ev_pct", "ev_connected")
LEVELS = ("mpc", "previous_plan", "rules", "release")
# device_refuses_point: the setpoints each simulated device may refuse, and how it says no
REFUSABLE = {"plc": ("phi_sh_272_kw", "phi_sh_273_kw", "phi_sh_274_kw", "p_sh_kw", "dhw_on",
                     "p_dhw_kw"),
             "inverter": ("p_bat_kw", "p_ev_kw", "p_pv_limit_kw")}
REFUSALS = {"plc": ("BadTypeMismatch", "BadNodeIdUnknown", "BadOutOfRange", "BadNotWritable"),
            "inverter": ("2", "3", "4")}  # Modbus exceptions 0x02, 0x03, 0x04


@dataclass(frozen=True)
class Fault:
    kind: str
    start: int          # first cycle index affected
    duration: int       # cycles affected
    target: str = ""    # signal faults: the signal; net faults: the device

    @property
    def end(self) -> int:
        """The first cycle index after the fault."""
        return self.start + self.duration


def make_schedule(n_cycles: int, seed: int, *, warmup: int = 2, max_gap: int = 6,
                  classes: Sequence[str] = tuple(FAULT_CLASSES)) -> list[Fault]:
    """Seeded, reproducible, non-overlapping faults on ``[warmup, n_cycles - 1)``."""
    rng = random.Random(seed)
    faults: list[Fault] = []
    i = warmup
    first = list(classes)
    rng.shuffle(first)

    def target_for(kind: str) -> str:
        if kind == "signal_flatline":
            return "t_dhw_c"  # the signal with a sample-count flat-line check (24 samples)
        if kind.startswith("signal_"):
            return rng.choice(STATE_SIGNALS)
        if kind.startswith("net_"):
            return rng.choice(DEVICES)
        if kind == "device_refuses_point":
            dev = rng.choice(DEVICES)
            return f"{dev}:{rng.choice(REFUSABLE[dev])}:{rng.choice(REFUSALS[dev])}"
        return ""

    for kind in first:  # coverage round: every class once, short, one clean cycle after
        if i + 1 >= n_cycles:
            break
        faults.append(Fault(kind, i, 1, target_for(kind)))
        i += 2
    while True:
        i += rng.randint(0, max_gap - 1)
        kind = rng.choice(list(classes))
        lo, hi = FAULT_CLASSES[kind]
        d = rng.randint(lo, hi)
        if i + d + 1 > n_cycles:
            break
        faults.append(Fault(kind, i, d, target_for(kind)))
        i += d + 1
    return faults


def fault_actions(schedule: Sequence[Fault]) -> dict[int, list[str]]:
    """``run_demo``'s ``faults``: cycle index → actions (``name`` or ``name:arg``)."""
    start = {"plc_kill": "kill_plc", "inverter_freeze": "freeze_inverter",
             "solver_failed": "solver_fail", "solver_timeout": "solver_timeout",
             "audit_disk_full": "audit_fail:disk_full", "audit_read_only": "audit_fail:read_only",
             "historian_down": "historian_down", "historian_slow": "historian_slow",
             "clock_jump": "clock_jump", "daemon_kill": "kill_daemon"}
    stop = {"plc_kill": "restart_plc", "inverter_freeze": "thaw_inverter",
            "solver_failed": "solver_ok", "solver_timeout": "solver_ok",
            "audit_disk_full": "audit_ok", "audit_read_only": "audit_ok",
            "historian_down": "historian_ok", "historian_slow": "historian_ok"}
    out: dict[int, list[str]] = {}
    for f in schedule:
        if f.kind == "device_refuses_point":  # target: device:point:reason
            out.setdefault(f.start, []).append(f"refuse:{f.target}")
            out.setdefault(f.end, []).insert(0, f"refuse_ok:{f.target.partition(':')[0]}")
        elif f.kind.startswith(("signal_", "net_")):
            family = f.kind.partition("_")[0]
            out.setdefault(f.start, []).append(f"{f.kind}:{f.target}")
            out.setdefault(f.end, []).insert(0, f"{family}_ok:{f.target}")
        else:
            out.setdefault(f.start, []).append(start[f.kind])
            if f.kind in stop:
                out.setdefault(f.end, []).insert(0, stop[f.kind])
    return out


def limits_from_maps(point_maps) -> dict[str, dict[str, tuple[float | None, float | None]]]:
    """Device name → point → (min, max) from the point maps (engineering units)."""
    return {pm.device.name: {n: (p.min, p.max) for n, p in pm.points.items()}
            for pm in point_maps}


def unsafe_writes(written: Mapping[str, Mapping[str, object]],
                  limits: Mapping[str, Mapping[str, tuple[float | None, float | None]]]
                  ) -> list[str]:
    """Points written (device → point → value) outside the point map's [min, max]."""
    bad = []
    for dev, pts in written.items():
        for name, v in pts.items():
            if v is None or isinstance(v, str):
                continue
            lo, hi = limits.get(dev, {}).get(name, (None, None))
            x = float(v)
            if x != x or (lo is not None and x < lo - 1e-6) or (hi is not None and x > hi + 1e-6):
                bad.append(f"{dev}.{name}={v!r} outside [{lo}, {hi}]")
    return bad


def _unsafe(e: Mapping, limits: Mapping) -> list[str]:
    """The event's unsafe writes: ``unsafe`` when the soak checked them as they happened (it
    keeps no ``written`` values then, to stay small), else from ``written``."""
    if "unsafe" in e:
        return list(e["unsafe"])
    return unsafe_writes(e.get("written") or {}, limits)


def memory_trend(rss_mb: Sequence[float], step_s: float = 900.0) -> dict:
    """RSS growth with the warm-up left out: the least-squares slope over the second half of
    the run. The first few hundred cycles fill allocator arenas, import-time and solver caches
    (a one-off rise that levels off); a leak shows as a slope that stays."""
    h = len(rss_mb) // 2
    tail = [float(v) for v in rss_mb[h:]]
    n = len(tail)
    slope = 0.0  # MB per cycle
    if n >= 2:
        xm, ym = (n - 1) / 2, sum(tail) / n
        slope = (sum((k - xm) * (v - ym) for k, v in enumerate(tail))
                 / sum((k - xm) ** 2 for k in range(n)))
    return {"memory_trend_mb": round(slope * max(n - 1, 0), 2),
            "memory_slope_from_cycle": h,
            "memory_slope_kb_per_cycle": round(slope * 1024, 3),
            "memory_mb_per_30_days": round(slope * 30 * 86400 / step_s, 1)}


def soak_metrics(events: Sequence[Mapping], schedule: Sequence[Fault],
                 audit_payloads: Mapping[str, Mapping], limits: Mapping, *,
                 rss_mb: Sequence[float], memory_from: int = 100, step_s: float = 900.0) -> dict:
    """The soak figures from per-cycle ``events`` (``i``, ``t0`` epoch s, ``cycle_id``,
    ``level``, ``audit_ok``, ``written`` device → point → value, ``crash``; the devices' own
    ``device_refusals`` and ``hb_with_refusal``) and the audit payloads present at the end
    (cycle id → payload)."""
    crashes = [e for e in events if e.get("crash")]
    unsafe = []
    undecided = []
    lost_storage = 0
    refused_then_stored = 0  # append refused in its cycle, row present at the end (re-appended)
    lost_other = []
    killed, unflagged = 0, []
    for e in events:
        if e.get("killed"):  # no decision of its own: the next process must record it
            killed += 1
            unsafe += [f"cycle {e['i']}: {u}"
                       for u in _unsafe(e, limits)]
            if f"{e['cycle_id']}-interrupted" not in audit_payloads:
                unflagged.append(e["i"])
            continue
        if e.get("crash"):
            undecided.append(e["i"])
            continue
        unsafe += [f"cycle {e['i']}: {u}" for u in _unsafe(e, limits)]
        p = audit_payloads.get(e["cycle_id"])
        level = (p or {}).get("fallback_level", e.get("level") if p is None else None)
        if level not in LEVELS:
            undecided.append(e["i"])
        if p is not None and e.get("audit_ok") is False:
            refused_then_stored += 1
        if p is None:
            if e.get("audit_ok") is False and e.get("storage_fault"):
                lost_storage += 1
            else:
                lost_other.append(e["i"])
    fallbacks = Counter(e.get("level") or ("killed" if e.get("killed") else "crash")
                        for e in events)
    by_i = {e["i"]: e for e in events}
    recovery: dict[str, float] = {}
    healthy: dict[str, float] = {}
    unrecovered: Counter = Counter()
    for f in schedule:
        if f.end not in by_i:
            continue
        t_end = by_i[f.end]["t0"]
        later = [by_i[k] for k in range(f.end, len(events)) if k in by_i]
        back = next((e["t0"] for e in later if e.get("level") == "mpc"), None)
        if back is None:
            unrecovered[f.kind] += 1
            continue
        recovery[f.kind] = max(recovery.get(f.kind, 0.0), float(back - t_end))
        ok = next((e["t0"] for e in later if e.get("healthy")), None)
        if ok is not None:
            healthy[f.kind] = max(healthy.get(f.kind, 0.0), float(ok - t_end))
    k0 = min(memory_from, max(0, len(rss_mb) // 4))
    growth = float(rss_mb[-1] - rss_mb[k0]) if len(rss_mb) > k0 else 0.0
    return {
        "cycles": len(events),
        "crashes": len(crashes),
        "crash_details": [f"cycle {e['i']}: {e['crash']}" for e in crashes][:20],
        "unsafe_setpoints": len(unsafe),
        "unsafe_details": unsafe[:20],
        "undecided_cycles": len(undecided),
        "audit_rows_present": len(audit_payloads),
        "audit_rows_lost": len(lost_other),
        "audit_rows_lost_cycles": lost_other[:20],
        "audit_rows_not_written_storage_fault": lost_storage,
        "audit_appends_refused": sum(e.get("audit_ok") is False for e in events),
        "audit_rows_stored_late": refused_then_stored,
        "killed_mid_write": killed,
        # cycles in which a device took a heartbeat while it or another refused a setpoint of
        # the same cycle (counted on the devices, not from the daemon's records): goal 0
        "heartbeat_with_refused_setpoint": sum(bool(e.get("hb_with_refusal")) for e in events),
        "device_refusals": sum(int(e.get("device_refusals") or 0) for e in events),
        "interrupted_unflagged": len(unflagged),
        "interrupted_unflagged_cycles": unflagged[:20],
        "fallbacks": dict(sorted(fallbacks.items())),
        "recovery_s": dict(sorted(recovery.items())),
        "recovery_healthy_s": dict(sorted(healthy.items())),
        "unrecovered_faults": dict(unrecovered),
        "faults_injected": dict(sorted(Counter(f.kind for f in schedule).items())),
        "memory_growth_mb": round(growth, 2),  # RSS, cycle k0 → end, warm-up included
        **memory_trend(rss_mb, step_s),  # the fitted slope over the second half: the goal
        "memory_from_cycle": k0,
        "rss_mb_peak": round(max(rss_mb), 1) if rss_mb else None,
        "rss_mb_start": round(rss_mb[k0], 1) if len(rss_mb) > k0 else None,
        "rss_mb_end": round(rss_mb[-1], 1) if rss_mb else None,
    }


def rss_mb() -> float:
    """The process's resident set size in MB (Linux ``/proc``; else the peak from rusage)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        import os

        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
