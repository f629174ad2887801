"""Comfort-band schedules evaluated at UTC instants: pure functions, no IO.

A ``BandSchedule`` (``prosumer_daemon.domain.params``) is written in *local* wall-clock time: a
default band, weekly rules (later rules win) and dated exceptions (win over every rule). The
controller works in UTC, so ``bands_at`` converts each instant to local time with ``zoneinfo``
before looking the band up; DST days therefore come out right (a rule "08:00–20:00" is 07:00–19:00
UTC in winter and 06:00–18:00 UTC in summer, and the 25-hour autumn day has 100 quarter-hours).

Intervals are half-open in local time: a rule from 08:00 to 20:00 holds at 08:00 and no longer at
20:00; an exception from 2021-12-24T00:00 to 2021-12-27T00:00 ends at midnight of the 27th.
Exceptions compare naive local wall-clock time, so during the repeated autumn hour both instants
that show 02:30 on the wall clock get the same band.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd

from prosumer_daemon.domain.params import BandSchedule
from prosumer_daemon.errors import InputError


def bands_at(
    schedule: BandSchedule, times_utc: Sequence[datetime] | pd.DatetimeIndex, tz: str
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper band (°C) of ``schedule`` at each instant of ``times_utc``.

    ``times_utc``: timezone-aware instants (UTC expected; other zones are converted);
    ``tz``: the IANA name of the schedule's local time zone, e.g. ``"Europe/Zurich"``.
    Returns ``(lo_c, hi_c)``, two float arrays of the same length as ``times_utc``.
    """
    if isinstance(times_utc, pd.DatetimeIndex):
        if times_utc.tz is None:
            raise InputError("bands_at needs timezone-aware instants (UTC), got a naive index")
        idx = times_utc
    else:
        items = list(times_utc)
        if any(t.utcoffset() is None for t in items):
            raise InputError("bands_at needs timezone-aware instants (UTC), got a naive one")
        idx = pd.to_datetime(items, utc=True)
    local = idx.tz_convert(ZoneInfo(tz))
    lo = np.full(len(local), float(schedule.default_lo_c))
    hi = np.full(len(local), float(schedule.default_hi_c))
    if len(local) == 0:
        return lo, hi

    if schedule.rules:
        weekday = np.asarray(local.day_of_week)  # 0 = Monday
        second_of_day = np.asarray(local.hour * 3600 + local.minute * 60 + local.second)
        for rule in schedule.rules:  # in order: a later rule overwrites an earlier one
            hit = (
                np.isin(weekday, rule.weekdays)
                & (second_of_day >= rule.start_min * 60)
                & (second_of_day < rule.end_min * 60)
            )
            lo[hit] = rule.lo_c
            hi[hit] = rule.hi_c

    if schedule.exceptions:
        wall = local.tz_localize(None).to_numpy()  # naive local wall-clock time
        for exc in schedule.exceptions:  # applied after the rules, so they win
            hit = (wall >= np.datetime64(exc.start_local)) & (wall < np.datetime64(exc.end_local))
            lo[hit] = exc.lo_c
            hi[hit] = exc.hi_c
    return lo, hi
