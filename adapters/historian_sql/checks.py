"""Per-signal quality checks on the newest raw samples: missing, NaN, stale, range, flat-line.

Pure functions, no IO. ``evaluate`` turns the rows read for one signal (newest first, raw units)
into a ``Sample`` in canonical units; a rejected sample keeps its time and (finite) value for the
record and says why in ``problem``. Checks run in this order and the first failure is reported:
no sample → NULL / not a number (text, blob) / NaN / inf → stale (older than ``max_age``) →
not boolean → out of range → flat-lined (same value within ``tolerance`` for ``samples``
samples, or for ``duration``).

Public API: ``evaluate``, ``fmt_age``, ``as_float``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import datetime, timedelta

from adapters.historian_sql.mapping import SignalConfig
from prosumer_daemon.ports import Sample


def fmt_age(delta: timedelta) -> str:
    """``timedelta`` → ``'2h05min'``, ``'14min'``, ``'45s'``."""
    s = int(round(delta.total_seconds()))
    sign, s = ("-", -s) if s < 0 else ("", s)
    if s < 120:
        return f"{sign}{s}s"
    h, rem = divmod(s, 3600)
    m = rem // 60
    if h >= 48:
        return f"{sign}{h / 24:.1f}d"
    return f"{sign}{h}h{m:02d}min" if h else f"{sign}{m}min"


def _num(x: float) -> str:
    return f"{x:.6g}"


def as_float(raw: object) -> float | None:
    """A stored value as a float, or None when it is not a number (e.g. text or a blob that a
    foreign writer left in a numeric SQLite column: dynamic typing lets it in)."""
    if isinstance(raw, str | bytes | bytearray | memoryview):
        return None
    try:
        return float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return None


def _flat(rows: Sequence[tuple[datetime, float]], cfg, value: float) -> str:
    """The flat-line message, or '' (rows: newest first, canonical, finite)."""
    run = 0
    for _t, v in rows:
        if abs(v - value) > cfg.tolerance:
            break
        run += 1
    if run < 2:
        return ""
    t_newest, t_start = rows[0][0], rows[run - 1][0]
    if cfg.samples is not None and run >= cfg.samples:
        return (f"flat-lined: {_num(value)} for the last {run} samples "
                f"(since {t_start.isoformat()}; limit {cfg.samples})")
    if cfg.duration is not None and t_newest - t_start >= cfg.duration:
        return (f"flat-lined: {_num(value)} unchanged for {fmt_age(t_newest - t_start)} "
                f"(since {t_start.isoformat()}; limit {fmt_age(cfg.duration)})")
    return ""


def evaluate(
    name: str,
    cfg: SignalConfig,
    rows: Sequence[tuple[datetime, float | None]],
    now_utc: datetime,
    searched_from: datetime | None = None,
) -> Sample:
    """Check one signal's rows (newest first, raw values) at ``now_utc`` → ``Sample``."""
    if not rows:
        since = f" since {searched_from.isoformat()}" if searched_from else ""
        return Sample(name, None, None, f"no sample{since} (missing, or stale beyond the "
                      f"look-back; max_age {fmt_age(cfg.max_age)})")
    t_newest, raw = rows[0]
    if raw is None:
        return Sample(name, t_newest, None, "value is NULL (missing; SQLite stores NaN as NULL)")
    number = as_float(raw)
    if number is None:
        return Sample(name, t_newest, None, f"value is not a number: {str(raw)[:40]!r}")
    raw = number
    if math.isnan(raw):
        return Sample(name, t_newest, None, "value is NaN")
    if math.isinf(raw):
        return Sample(name, t_newest, None, f"value is not finite ({raw})")
    a, b = cfg.factor_offset(name)
    value = a * raw + b
    age = now_utc - t_newest
    if age > cfg.max_age:
        return Sample(name, t_newest, value, f"stale: newest sample {t_newest.isoformat()} is "
                      f"{fmt_age(age)} old (max_age {fmt_age(cfg.max_age)})")
    if cfg.boolean and value not in (0.0, 1.0):
        return Sample(name, t_newest, value, f"not a boolean: {_num(value)} (expected 0 or 1)")
    lo = -math.inf if cfg.min is None else cfg.min
    hi = math.inf if cfg.max is None else cfg.max
    if not lo <= value <= hi:
        return Sample(name, t_newest, value, f"out of range: {_num(value)} outside "
                      f"[{_num(lo)}, {_num(hi)}]")
    if cfg.flatline is not None:
        finite = []
        for t, r in rows:
            r = as_float(r)
            if r is None or not math.isfinite(r):
                break
            finite.append((t, a * r + b))
        problem = _flat(finite, cfg.flatline, value)
        if problem:
            return Sample(name, t_newest, value, problem)
    return Sample(name, t_newest, value)
