"""Local-time schedules of the twin: occupancy (internal gains) and window openings.

Schedules are written in local wall time (``TwinParams.timezone``, DST-aware) and turned into
UTC here. Random parts are seeded per local day (``numpy.random.default_rng([seed, stream,
date ordinal])``), so a day's draws do not depend on which range is simulated.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd

from prosumer_daemon.simulation.twin.params import AiringParams, OccupancyParams, WindowEvent

STREAM_GAINS = 11
STREAM_AIRING = 12


def local_to_utc(local: datetime, tz: ZoneInfo) -> datetime:
    """A naive local wall time as an aware UTC datetime (first occurrence in a repeated hour)."""
    return local.replace(tzinfo=tz, fold=0).astimezone(UTC)


def occupancy_fraction(starts_utc: pd.DatetimeIndex, occ: OccupancyParams, tz: ZoneInfo,
                       seed: int) -> np.ndarray:
    """Fraction of the peak internal gain for intervals starting at ``starts_utc`` (local-hour
    profile, weekday or weekend, times the seeded day factor)."""
    local = starts_utc.tz_convert(tz)
    hour = local.hour.to_numpy()
    weekend = local.day_of_week.to_numpy() >= 5
    frac = np.where(weekend, np.asarray(occ.weekend)[hour], np.asarray(occ.weekday)[hour])
    if occ.daily_variation_std > 0:
        days = np.array([d.toordinal() for d in local.date])
        factors = {d: max(0.0, 1.0 + occ.daily_variation_std * float(
            np.random.default_rng([seed, STREAM_GAINS, d]).standard_normal()))
            for d in np.unique(days).tolist()}
        frac = frac * np.array([factors[d] for d in days.tolist()])
    return frac


@dataclass(frozen=True)
class OpenWindows:
    """Window openings in UTC as arrays: [start, end) in ns since the epoch, room index, UA."""

    start_ns: np.ndarray
    end_ns: np.ndarray
    room: np.ndarray
    ua_kw_per_k: np.ndarray

    def extra_ua(self, t_ns: np.ndarray, n_rooms: int) -> np.ndarray | None:
        """Added air-to-ambient conductance [kW/K] per sub-step start ``t_ns`` and room, shape
        (len(t_ns), n_rooms); None if no window is open at any of them."""
        if self.start_ns.size == 0:
            return None
        hit = (self.start_ns[None, :] <= t_ns[:, None]) & (t_ns[:, None] < self.end_ns[None, :])
        if not hit.any():
            return None
        out = np.zeros((len(t_ns), n_rooms))
        for k in np.flatnonzero(hit.any(axis=0)):
            out[hit[:, k], self.room[k]] += self.ua_kw_per_k[k]
        return out


def window_openings(events: tuple[WindowEvent, ...], airing: AiringParams | None,
                    room_names: tuple[str, ...], tz: ZoneInfo, seed: int,
                    first_utc: datetime, last_utc: datetime) -> OpenWindows:
    """Scheduled events plus, if configured, random airing on every local day that overlaps
    [first_utc, last_utc]."""
    index = {n: i for i, n in enumerate(room_names)}
    rows: list[tuple[datetime, datetime, int, float]] = [
        (local_to_utc(e.start_local, tz), local_to_utc(e.end_local, tz), index[e.room],
         e.ua_kw_per_k) for e in events]
    if airing is not None and airing.events_per_day > 0:
        day = first_utc.astimezone(tz).date() - timedelta(days=1)
        last_day = last_utc.astimezone(tz).date()
        while day <= last_day:
            rng = np.random.default_rng([seed, STREAM_AIRING, day.toordinal()])
            midnight = datetime(day.year, day.month, day.day)
            for name in airing.rooms:
                n = int(rng.poisson(airing.events_per_day))
                starts = rng.uniform(airing.window_start_min, airing.window_end_min, n)
                lengths = rng.uniform(airing.duration_min_lo, airing.duration_min_hi, n)
                for s, d in zip(starts.tolist(), lengths.tolist(), strict=True):
                    begin = local_to_utc(midnight + timedelta(minutes=s), tz)
                    rows.append((begin, begin + timedelta(minutes=d), index[name],
                                 airing.ua_kw_per_k))
            day += timedelta(days=1)

    def ns(t: datetime) -> int:
        return int(pd.Timestamp(t).value)

    return OpenWindows(
        start_ns=np.array([ns(r[0]) for r in rows], dtype=np.int64),
        end_ns=np.array([ns(r[1]) for r in rows], dtype=np.int64),
        room=np.array([r[2] for r in rows], dtype=int),
        ua_kw_per_k=np.array([r[3] for r in rows], dtype=float),
    )
