"""The driver's EV plan from a CSV file (DESIGN §1: EV availability is driver input).

``arrival_utc,departure_utc[,trip_kwh]`` with ISO times carrying a UTC offset; re-read when the
file changes; a bad edit keeps the last good schedule and is reported once. Touches only the file.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import structlog

from prosumer_daemon.domain.signals import EvSession

log = structlog.get_logger("prosumer_daemon.ev_schedule")


class EvSchedule:
    """The EV sessions of a schedule file (see the module doc)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._stamp: tuple[float, int] | None = None
        self._sessions: list[EvSession] = []
        self.last_error = ""

    def sessions(self) -> list[EvSession]:
        try:
            st = self.path.stat()
        except OSError as err:
            self._report(f"{self.path}: {err}")
            return self._sessions
        stamp = (st.st_mtime, st.st_size)
        if stamp == self._stamp:
            return self._sessions
        self._stamp = stamp
        try:
            df = pd.read_csv(self.path)
            rows = []
            for i, r in df.iterrows():
                a = pd.Timestamp(r["arrival_utc"])
                d = pd.Timestamp(r["departure_utc"])
                if a.tzinfo is None or d.tzinfo is None:
                    raise ValueError(f"row {i + 2}: times need a UTC offset")
                if d <= a:
                    raise ValueError(f"row {i + 2}: departure_utc is not after arrival_utc")
                trip = (float(r["trip_kwh"]) if "trip_kwh" in df and pd.notna(r["trip_kwh"])
                        else 0.0)
                rows.append(EvSession(a.tz_convert("UTC").to_pydatetime(),
                                      d.tz_convert("UTC").to_pydatetime(), trip))
        except (OSError, ValueError, KeyError) as err:
            self._report(f"{self.path}: {err}")
            return self._sessions
        self._sessions = sorted(rows, key=lambda s: s.arrival_utc)
        self.last_error = ""
        return self._sessions

    def _report(self, msg: str) -> None:
        if msg != self.last_error:
            log.warning("ev_schedule_rejected", error=msg)
        self.last_error = msg
