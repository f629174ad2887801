"""Time handling shared by the forecast adapters: parse the services' times as UTC and put
their values on the 15-min grid exactly.

* **Interval means** (irradiance, carbon intensity): a value labelled at the *end* of its
  interval (Open-Meteo radiation: "preceding 15 min / hour mean") or at its *start*
  (Electricity Maps: the hour beginning at ``datetime``) is held over each quarter hour of its
  interval — the mean of the four quarters is the hourly mean, so nothing is invented or lost.
* **Instants** (Open-Meteo ``temperature_2m``: the value at the time): the quarter
  ``[t, t + 15 min)`` gets the mean of the straight line between the instants around it, i.e.
  the linear interpolation at ``t + 7.5 min``; only between two given instants.

Pure functions, no IO.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta

from prosumer_daemon.ports import ForecastFetchError

QUARTER = timedelta(minutes=15)


def parse_time(text: object, what: str, *, naive_is_utc: bool) -> datetime:
    """An ISO 8601 time as aware UTC. ``naive_is_utc``: a time without offset is UTC (the
    answer said so, e.g. Open-Meteo's ``utc_offset_seconds: 0``); otherwise it is refused."""
    if not isinstance(text, str):
        raise ForecastFetchError(f"{what} is {text!r}, expected an ISO 8601 time", "malformed")
    try:
        t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError as err:
        raise ForecastFetchError(f"{what} {text!r} is not an ISO 8601 time", "malformed") \
            from err
    if t.utcoffset() is None:
        if not naive_is_utc:
            raise ForecastFetchError(f"{what} {text!r} has no time zone", "malformed")
        return t.replace(tzinfo=UTC)
    return t.astimezone(UTC)


def check_times(times: Sequence[datetime], what: str, steps_min: Sequence[int]) -> int:
    """The step (minutes) of ``times``: strictly increasing, one step out of ``steps_min``,
    on the 15-min grid; ForecastFetchError naming the first bad time otherwise."""
    if len(times) < 2:
        if len(times) == 1 and times[0].minute % 15 == 0 and times[0].second == 0:
            return steps_min[0]
        raise ForecastFetchError(f"{what}: {len(times)} time(s), too few for a forecast",
                                 "horizon")
    step = times[1] - times[0]
    if step.total_seconds() / 60 not in steps_min:
        raise ForecastFetchError(f"{what}: step {step} between {times[0].isoformat()} and "
                                 f"{times[1].isoformat()}, expected one of {list(steps_min)} min",
                                 "malformed")
    for i in range(1, len(times)):
        if times[i] - times[i - 1] != step:
            kind = "not increasing" if times[i] <= times[i - 1] else "a gap"
            raise ForecastFetchError(f"{what}[{i}] {times[i].isoformat()}: times are {kind} "
                                     f"(step {step} expected)", "malformed")
    if times[0].minute % 15 or times[0].second or times[0].microsecond:
        raise ForecastFetchError(f"{what}[0] {times[0].isoformat()} is not on the 15-min grid",
                                 "malformed")
    return int(step.total_seconds() // 60)


def numbers(values: object, n: int, what: str) -> list[float | None]:
    """A JSON array of ``n`` numbers or nulls (None); NaN/inf, text and wrong lengths refused."""
    if not isinstance(values, list):
        raise ForecastFetchError(f"{what} is missing or not an array", "malformed")
    if len(values) != n:
        raise ForecastFetchError(f"{what} has {len(values)} values for {n} times", "malformed")
    out: list[float | None] = []
    for i, v in enumerate(values):
        if v is None:
            out.append(None)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ForecastFetchError(f"{what}[{i}] is {v!r}, not a number", "malformed")
        elif not math.isfinite(v):
            raise ForecastFetchError(f"{what}[{i}] is {v}, not a finite number", "malformed")
        else:
            out.append(float(v))
    return out


def hold_means(times: Sequence[datetime], values: Sequence[float | None], step_min: int,
               label: str) -> dict[datetime, float]:
    """Interval means on the quarter hours they cover (module doc); ``label`` "start" or
    "end" of the interval; nulls give nothing."""
    step = timedelta(minutes=step_min)
    out: dict[datetime, float] = {}
    for t, v in zip(times, values, strict=True):
        if v is None:
            continue
        begin = t if label == "start" else t - step
        for k in range(step_min // 15):
            out[begin + k * QUARTER] = v
    return out


def interpolate_instants(times: Sequence[datetime], values: Sequence[float | None]
                         ) -> dict[datetime, float]:
    """Quarter-hour means of a quantity given as instants (module doc)."""
    out: dict[datetime, float] = {}
    for (t1, v1), (t2, v2) in zip(zip(times, values, strict=True),
                                  zip(times[1:], values[1:], strict=True), strict=False):
        if v1 is None or v2 is None:
            continue
        span = (t2 - t1).total_seconds()
        q = t1
        while q < t2:
            w = ((q - t1).total_seconds() + 450.0) / span
            out[q] = v1 + w * (v2 - v1)
            q += QUARTER
    return out


def covered_run(start: datetime, n: int, columns: dict[str, dict[datetime, float]]
                ) -> list[datetime]:
    """The quarter hours from ``start`` (at most ``n``) for which every column has a value,
    up to the first gap."""
    run = []
    for k in range(n):
        t = start + k * QUARTER
        if not all(t in col for col in columns.values()):
            break
        run.append(t)
    return run


def floor_quarter(t: datetime) -> datetime:
    t = t.astimezone(UTC)
    return t.replace(minute=t.minute - t.minute % 15, second=0, microsecond=0)
