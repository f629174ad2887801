"""A ``ForecastSource`` for the cycle: ``forecasting.ForecastBuilder`` fed from the historian.

Each call reads the last ``lookback`` (default: the builder's ``ForecastSettings.lookback_days``,
as far back as its load and DHW forecasters look) of the
persistence signals (``p_fix_kw``, ``dhw_draw_l``, ``p_pv_kw``, ``t_amb_c``, ``ghi_w_per_m2``)
with ``Historian.history``, snaps them onto the 15-min grid and calls ``ForecastBuilder.build``.
Weather and carbon intensity come from the builder's ``inputs`` table (the demo: the shipped
reference data with the emulated NWP errors); with ``inputs`` (a
``runtime.forecast_sources.ForecastInputs``: Open-Meteo, Electricity Maps or the table, with
their schedule, cache and fallbacks; production, with ``ForecastSettings.for_table``) that
table is rebuilt every cycle from the sources, the weather climatology from this history.
When a history read fails (historian down), the column's last good rows are used for at most
``max_stale`` (2 h, the cycle's ``max_blind_s``); the forecast from them is persistence from an
older point. Touches only the historian port.
"""

from __future__ import annotations

from datetime import datetime, timedelta

import pandas as pd
import structlog

from prosumer_daemon.domain.signals import Forecasts
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.forecasting.builder import ForecastBuilder, History
from prosumer_daemon.ports import EvSchedule, Historian

log = structlog.get_logger("prosumer_daemon.forecast_source")


class HistorianForecasts:
    """``__call__(t0) -> Forecasts`` from the historian's recent history and a ForecastBuilder;
    ``ev_schedule`` (optional) refreshes the driver's EV
    plan every cycle."""

    def __init__(self, builder: ForecastBuilder, historian: Historian,
                 lookback: timedelta | None = None, ev_schedule: EvSchedule | None = None,
                 max_stale: timedelta = timedelta(hours=2), inputs=None):
        self.inputs = inputs  # ForecastInputs: weather and carbon from the forecast sources
        if lookback is None:
            lookback = timedelta(days=builder.settings.lookback_days)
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
        index = pd.date_range(t0_utc - self.lookback, t0_utc, freq=QUARTER_HOUR)
        hist = History(index)
        for col in History.COLUMNS:
            for t, v in self._rows(col, t0_utc):
                ts = pd.Timestamp(t).floor(QUARTER_HOUR)
                if ts in hist.pos and ts < pd.Timestamp(t0_utc):
                    hist.put(ts.to_pydatetime(), **{col: v})
        return hist

    def close(self) -> None:
        """Close the forecast sources' clients (the cycle's ``close``)."""
        if self.inputs is not None:
            self.inputs.close()

    def __call__(self, t0_utc: datetime) -> Forecasts:
        if self.ev_schedule is not None:
            self.builder.sessions = self.ev_schedule.sessions()
        hist = self.history(t0_utc)
        if self.inputs is not None:
            self.builder.inputs = self.inputs.table(t0_utc, self.builder.n, hist)
        return self.builder.build(t0_utc, hist)
