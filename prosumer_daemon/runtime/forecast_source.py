"""A ``ForecastSource`` for the cycle: the virtual experiment's ``ForecastBuilder`` fed from the
historian instead of an in-memory history.

Each call reads the last ``lookback`` (8 days: the DHW forecaster looks one week back) of the
persistence signals (``p_fix_kw``, ``dhw_draw_l``, ``p_pv_kw``, ``t_amb_c``, ``ghi_w_per_m2``)
with ``Historian.history``, snaps them onto the 15-min grid and calls ``ForecastBuilder.build``.
Weather and carbon intensity come from the builder's ``inputs`` table (the demo: the shipped
reference data with the emulated NWP errors; production: a forecast table, see
``forecast_table_scenario``). When a history read fails (historian down), the column's last good
rows are used for at most ``max_stale`` (2 h, the cycle's ``max_blind_s``); the forecast from them
is persistence from an older point. Touches only the historian port.
"""

from __future__ import annotations

from dataclasses import replace
from datetime import datetime, timedelta
from pathlib import Path

import pandas as pd
import structlog

from prosumer_daemon.domain.signals import Forecasts
from prosumer_daemon.ports import Historian
from prosumer_daemon.simulation.experiment import STEP, ForecastBuilder, History
from prosumer_daemon.simulation.reference_data import EvSession
from prosumer_daemon.simulation.scenario_config import ForecastSettings, Scenario

log = structlog.get_logger("prosumer_daemon.forecast_source")


class EvSchedule:
    """The driver's EV plan (DESIGN §1: EV availability is driver input) from a CSV file with
    ``arrival_utc,departure_utc[,trip_kwh]`` (ISO times with offset). Re-read when the file
    changes; a bad edit keeps the last good schedule and is reported once."""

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


class HistorianForecasts:
    """``__call__(t0) -> Forecasts`` from the historian's recent history and a ForecastBuilder;
    ``ev_schedule`` (optional) refreshes the driver's EV plan every cycle."""

    def __init__(self, builder: ForecastBuilder, historian: Historian,
                 lookback: timedelta = timedelta(days=8), ev_schedule: EvSchedule | None = None,
                 max_stale: timedelta = timedelta(hours=2)):
        self.builder, self.historian, self.lookback = builder, historian, lookback
        self.ev_schedule = ev_schedule
        self.max_stale = max_stale
        self._last: dict[str, tuple[datetime, list]] = {}  # column → (read at, rows)
        self._failing: set[str] = set()

    def _rows(self, col: str, t0_utc: datetime) -> list:
        """The column's rows of the look-back; the last good ones (≤ ``max_stale`` old) when
        the read fails, else the error."""
        try:
            rows = self.historian.history(col, t0_utc - self.lookback, t0_utc)
        except Exception as err:
            read_at, rows = self._last.get(col, (None, None))
            if rows is None or not timedelta(0) <= t0_utc - read_at <= self.max_stale:
                raise
            if col not in self._failing:
                log.warning("forecast_history_stale", column=col, since=read_at.isoformat(),
                            error=f"{type(err).__name__}: {err}")
            self._failing.add(col)
            return rows
        if col in self._failing:
            log.info("forecast_history_fresh", column=col)
            self._failing.discard(col)
        self._last[col] = (t0_utc, rows)
        return rows

    def history(self, t0_utc: datetime) -> History:
        index = pd.date_range(t0_utc - self.lookback, t0_utc, freq=STEP)
        hist = History(index)
        for col in History.COLUMNS:
            for t, v in self._rows(col, t0_utc):
                ts = pd.Timestamp(t).floor(STEP)
                if ts in hist.pos and ts < pd.Timestamp(t0_utc):
                    hist.put(ts.to_pydatetime(), **{col: v})
        return hist

    def __call__(self, t0_utc: datetime) -> Forecasts:
        if self.ev_schedule is not None:
            self.builder.sessions = self.ev_schedule.sessions()
        return self.builder.build(t0_utc, self.history(t0_utc))


def forecast_table_scenario(scn: Scenario) -> Scenario:
    """``scn`` with zero weather and carbon errors: for a real forecast table as ``inputs`` (the
    table already *is* the forecast, so the NWP emulator must not add errors)."""
    f = scn.forecasts
    settings = ForecastSettings(weather_sigma_t_c_per_sqrt_h=0.0,
                                weather_sigma_ghi_rel_per_sqrt_h=0.0,
                                weather_issue_every_h=0.25, carbon="perfect",
                                load_tau_h=f.load_tau_h)
    return replace(scn, forecasts=settings)


def table_scenario(timezone: str = "Europe/Zurich", seed: int = 0) -> Scenario:
    """A minimal Scenario for ``ForecastBuilder`` in production: only its forecast settings
    (no errors added to the forecast table) and seed are used."""
    from datetime import UTC
    from pathlib import Path

    t = datetime(2000, 1, 1, tzinfo=UTC)
    base = Scenario("forecast-table", "", timezone, t, t, t, Path(), Path(), seed,
                    ForecastSettings(), False)
    return forecast_table_scenario(base)
