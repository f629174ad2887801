"""A scenario's own input tables (issue 13): weather, carbon intensity, uncontrolled load,
hot-water draws and EV sessions from CSV files, resampled exactly onto the 15-min grid.

Format of every series file (one header line, comma separated):

* a ``time`` column: ISO 8601 with a UTC offset (``2023-02-01T00:00:00+01:00``) or naive times
  in the scenario's ``data.timezone``; each row is the **start** of the interval its values
  describe; rows strictly increasing, one step throughout — 1, 3, 5, 15, 30 or 60 minutes (any
  step that divides 15 or is a multiple of 15 dividing 60);
* value columns, per file: weather ``t_amb_c`` and ``ghi_w_per_m2`` (interval means; optional
  ``dni_w_per_m2``/``dhi_w_per_m2`` are read and kept), carbon ``ci_g_per_kwh``, load
  ``p_fix_kw`` (interval means), hot water ``dhw_draw_l`` (litres **in** each interval).

Onto 15 min: means of finer steps average (draws add up); a coarser step's value holds over its
quarter hours (draws split evenly) — exact for interval means and totals. EV sessions:
``arrival,departure[,trip_kwh]`` with the same time rules. Every problem (missing column, wrong
step, a gap, a value out of range, too short a period) is a ``DataError`` naming the file, the row
or time and the value. Reads only the files the scenario names.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd

from prosumer_daemon.domain.signals import EvSession
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.errors import DataError

STEPS_MIN = (1, 3, 5, 15, 30, 60)
#: file role → (columns, plausible range, how 15-min values are formed: "mean" or "sum")
SERIES = {
    "weather": ({"t_amb_c": (-60.0, 60.0), "ghi_w_per_m2": (0.0, 1500.0)}, "mean"),
    "carbon": ({"ci_g_per_kwh": (0.0, 3000.0)}, "mean"),
    "load": ({"p_fix_kw": (0.0, 1000.0)}, "mean"),
    "hot_water": ({"dhw_draw_l": (0.0, 10000.0)}, "sum"),
}
OPTIONAL = {"weather": {"dni_w_per_m2": (0.0, 1500.0), "dhi_w_per_m2": (0.0, 1500.0)}}


@dataclass(frozen=True)
class ScenarioData:
    """The files of a scenario (absolute paths) and the time zone of naive times."""

    weather: Path
    carbon: Path
    load: Path
    hot_water: Path
    ev_sessions: Path | None = None
    timezone: str = "UTC"


def _times(raw: pd.Series, tz: str, where: str) -> pd.DatetimeIndex:
    try:
        parsed = [pd.Timestamp(v) for v in raw.astype(str)]
    except (ValueError, TypeError) as err:
        raise DataError(f"{where}: time: cannot parse: {err}") from err
    out = []
    for i, t in enumerate(parsed):
        if pd.isna(t):
            raise DataError(f"{where}: row {i + 2}: time is empty")
        out.append(t.tz_localize(tz) if t.tzinfo is None else t)
    return pd.DatetimeIndex([t.tz_convert("UTC") for t in out]).as_unit("ns")


def read_series(path: Path, role: str, tz: str = "UTC") -> pd.DataFrame:
    """One series file as a 15-min frame (UTC interval starts; module doc)."""
    columns, how = SERIES[role]
    where = f"{path} ({role})"
    try:
        df = pd.read_csv(path, comment="#")
    except (OSError, ValueError) as err:
        raise DataError(f"{where}: cannot read: {err}") from err
    missing = [c for c in ("time", *columns) if c not in df.columns]
    if missing:
        raise DataError(f"{where}: missing column(s) {missing}; has {list(df.columns)}")
    if len(df) < 2:
        raise DataError(f"{where}: needs at least two rows, has {len(df)}")
    idx = _times(df["time"], tz, where)
    steps = np.diff(idx.asi8) / 60e9
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise DataError(f"{where}: row {i + 3}: time {idx[i + 1].isoformat()} is not after "
                        f"{idx[i].isoformat()}")
    step = float(steps[0])
    if step not in STEPS_MIN:
        raise DataError(f"{where}: step of {step:g} min; use one of {list(STEPS_MIN)} min")
    bad = np.flatnonzero(steps != step)
    if len(bad):
        i = int(bad[0])
        raise DataError(f"{where}: gap or step change after {idx[i].isoformat()} "
                        f"(next row {idx[i + 1].isoformat()}, the step is {step:g} min)")
    if (idx[0] - idx[0].floor("15min")) % pd.Timedelta(minutes=step) != pd.Timedelta(0) or (
            step >= 15 and idx[0] != idx[0].floor(f"{int(step)}min")):
        raise DataError(f"{where}: the first time {idx[0].isoformat()} is not on the "
                        f"{step:g}-min grid")
    cols = {**columns, **{c: r for c, r in OPTIONAL.get(role, {}).items() if c in df.columns}}
    values = {}
    for c, (lo, hi) in cols.items():
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(v) | (v < lo) | (v > hi))
        if len(bad):
            i = int(bad[0])
            raise DataError(f"{where}: {c} at {idx[i].isoformat()} (row {i + 2}): "
                            f"{df[c].iloc[i]} is not a number in [{lo:g}, {hi:g}]")
        values[c] = v
    frame = pd.DataFrame(values, index=idx)
    if step < 15:
        per = int(15 // step)
        q = frame.index.floor("15min")
        grouped = frame.groupby(q)
        counts = grouped.size()
        out = grouped.sum() if how == "sum" else grouped.mean()
        out = out[counts == per]  # only whole quarter hours
    elif step == 15:
        out = frame
    else:
        per = int(step // 15)
        rep = np.repeat(frame.to_numpy(float), per, axis=0)
        if how == "sum":
            rep = rep / per
        start = frame.index[0]
        out = pd.DataFrame(rep, columns=frame.columns,
                           index=pd.date_range(start, periods=len(rep), freq="15min"))
    out.index.name = "start_utc"
    return out


def read_sessions(path: Path, tz: str = "UTC") -> list[EvSession]:
    where = f"{path} (ev_sessions)"
    try:
        df = pd.read_csv(path, comment="#")
    except (OSError, ValueError) as err:
        raise DataError(f"{where}: cannot read: {err}") from err
    missing = [c for c in ("arrival", "departure") if c not in df.columns]
    if missing:
        raise DataError(f"{where}: missing column(s) {missing}; has {list(df.columns)}")
    arr, dep = _times(df["arrival"], tz, where), _times(df["departure"], tz, where)
    trip = (pd.to_numeric(df["trip_kwh"], errors="coerce").to_numpy(float)
            if "trip_kwh" in df else np.zeros(len(df)))
    out = []
    for i in range(len(df)):
        if not dep[i] > arr[i]:
            raise DataError(f"{where}: row {i + 2}: departure {dep[i].isoformat()} is not after "
                            f"arrival {arr[i].isoformat()}")
        if not (np.isfinite(trip[i]) and trip[i] >= 0):
            raise DataError(f"{where}: row {i + 2}: trip_kwh {df['trip_kwh'].iloc[i]!r} is not "
                            "a number ≥ 0")
        if out and arr[i] < out[-1].departure_utc:
            raise DataError(f"{where}: row {i + 2}: arrival {arr[i].isoformat()} overlaps the "
                            "previous session")
        out.append(EvSession(arr[i].to_pydatetime(), dep[i].to_pydatetime(), float(trip[i])))
    return out


def load_scenario_inputs(data: ScenarioData, start_utc: datetime, end_utc: datetime
                         ) -> pd.DataFrame:
    """The five input columns on the 15-min intervals starting in ``[start_utc, end_utc)``;
    DataError naming the file when one does not cover that period."""
    frames = []
    for role in SERIES:
        f = read_series(getattr(data, role), role, data.timezone)
        need = pd.date_range(start_utc, end_utc - QUARTER_HOUR, freq="15min")
        have = f.reindex(need)
        gaps = have.index[have.isna().any(axis=1)]
        if len(gaps):
            raise DataError(f"{getattr(data, role)} ({role}): no data for {len(gaps)} quarter "
                            f"hour(s) the scenario needs, first {gaps[0].isoformat()} (needs "
                            f"{start_utc.isoformat()} … {end_utc.isoformat()}: the history, "
                            "the test period and one horizon)")
        frames.append(have)
    out = pd.concat(frames, axis=1)
    out.index.name = "start_utc"
    return out


def needed_range(history_start_utc: datetime, end_utc: datetime,
                 horizon: timedelta) -> tuple[datetime, datetime]:
    """What a scenario's tables must cover: a day before the history (persistence) to one
    horizon after the test period (the forecasts of its last cycle) and a day more."""
    return history_start_utc - timedelta(days=1), end_utc + horizon + timedelta(days=1)
