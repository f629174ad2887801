"""The forecast table as a ``ForecastSource`` (``table``): for sites with their own forecast job.

A CSV with ``time_utc`` (the start of each 15-min interval, ISO 8601; naive times are UTC) and
the quantity columns (``t_amb_c``, ``ghi_w_per_m2``, ``ci_g_per_kwh``; more are passed on). The
file is re-read when its modification time or size changes, so the job can replace it at any
time (write a temporary file and rename it). ``issued_utc`` is the file's modification time;
the series is the run of 15-min rows from the start with a finite value in every requested
column, up to the first gap. Touches: reads the file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from adapters.forecast.series import QUARTER, floor_quarter
from prosumer_daemon.ports import ForecastFetchError, ForecastSeries


class TableSource:
    """``ForecastSource`` over a CSV forecast table (module docstring)."""

    def __init__(self, path: str | Path, columns: Sequence[str], *, name: str = "table",
                 min_horizon_h: float = 1.0):
        self.path, self.name = Path(path), name
        self.quantities = tuple(columns)
        self.min_horizon_h = float(min_horizon_h)
        self._stamp: tuple[float, int] | None = None
        self._rows: dict[datetime, dict[str, float]] = {}
        self._issued: datetime | None = None

    def close(self) -> None:
        return None

    def _load(self) -> None:
        import pandas as pd

        try:
            st = self.path.stat()
        except OSError as err:
            raise ForecastFetchError(f"table {self.path}: {type(err).__name__}: {err}",
                                     "unreachable") from None
        stamp = (st.st_mtime, st.st_size)
        if stamp == self._stamp:
            return
        try:
            df = pd.read_csv(self.path)
            times = pd.to_datetime(df["time_utc"], utc=True, format="ISO8601")
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ForecastFetchError(f"table {self.path}: cannot read the forecast table "
                                     f"({type(err).__name__}: {err})", "malformed") from None
        missing = [c for c in self.quantities if c not in df.columns]
        if missing:
            raise ForecastFetchError(f"table {self.path}: missing column(s) "
                                     f"{', '.join(missing)}", "malformed")
        rows: dict[datetime, dict[str, float]] = {}
        for i, t in enumerate(times):
            t = t.to_pydatetime()
            if t.minute % 15 or t.second:
                raise ForecastFetchError(f"table {self.path}: row {i + 2} time_utc "
                                         f"{t.isoformat()} is not on the 15-min grid",
                                         "malformed")
            rows[t] = {c: float(df[c].iloc[i]) for c in self.quantities}
        self._rows, self._stamp = rows, stamp
        self._issued = datetime.fromtimestamp(st.st_mtime, UTC)

    def fetch(self, start_utc: datetime, horizon_h: float, now_utc: datetime,
              deadline_s: float) -> ForecastSeries:
        self._load()
        start = floor_quarter(start_utc)
        run = []
        for k in range(int(math.ceil(horizon_h * 4))):
            t = start + k * QUARTER
            row = self._rows.get(t)
            if row is None or not all(math.isfinite(v) for v in row.values()):
                break
            run.append(t)
        if len(run) < self.min_horizon_h * 4:
            raise ForecastFetchError(
                f"table {self.path}: {len(run) / 4:g} h of finite rows from "
                f"{start.isoformat()}, at least {self.min_horizon_h:g} h needed", "horizon")
        return ForecastSeries(self.name, self._issued or now_utc, tuple(run),
                              {c: tuple(self._rows[t][c] for t in run) for c in self.quantities},
                              {}, "forecast", now_utc)
