"""Weather and carbon intensity for the cycle from forecast services: schedule, cache, fallback.

``ForecastInputs.table(t0, n, history)`` returns the 15-min table ``[t0, t0 + n·15 min)`` the
``ForecastBuilder`` plans on (``t_amb_c``, ``ghi_w_per_m2``, ``ci_g_per_kwh``, and what else the
weather source gives: ``dni_w_per_m2``, ``dhi_w_per_m2``, ``gti_w_per_m2.<array>``), from two
``ForecastSource`` ports (``weather``, ``carbon``: Open-Meteo, Electricity Maps or the table).

**Schedule.** Time is the cycle's ``t0`` (the wall clock's slot in production, simulated slots in
tests). A source is asked again once its last good fetch is ``refresh`` old (weather 1 h, carbon
15 min by default); after a failure at every cycle, except that a rate limit's ``Retry-After``
is honoured. Each fetch runs in its own daemon thread (with the adapter's own timeouts, bounded
retries and a total ``fetch_deadline_s``); the cycle waits for all of them together at most
``fetch_budget_s`` and then goes on with what it has — a fetch that answers later is taken by
the next cycle. So the cycle never waits on the network longer than its budget.

**Fallback** (per input, in this order):

* weather — the last issued forecast while it is at most ``max_age`` old (issue time), beyond its
  end the same forecast shifted by whole days (persistence of the forecast day), then the
  climatology from the historian: the mean over the last ``climatology_days`` days at each time
  of day of the measured ``t_amb_c`` and ``ghi_w_per_m2``;
* carbon — the last forecast while at most ``max_age`` old, beyond its end (and once it is
  older) the profile of the recorded intensity of the last ``profile_days`` days plus the last
  anomaly decaying (``CarbonForecaster(mode="history")``), from the source's recent history
  (Electricity Maps ``/history``) and the first hour of every forecast taken; with under a day
  recorded, persistence of the last value; else ``fallback_ci_g_per_kwh`` if configured.

An input whose forecast is older than ``max_age`` (or that never had one) is **degraded**: the
plan runs on the fallback forecaster alone. Per input the state is ``ok``, ``stale`` (the last
fetch failed or ran past the budget; a cached forecast is used) or ``degraded``; changes are
logged once each: ``source_lost`` (warning: the problem and what is used instead),
``source_degraded`` (warning: past the maximum age) and ``source_recovered`` (info). ``status()``
is the ``forecast_sources`` entry of ``status.json``; ``degraded_inputs()`` names the degraded
inputs and why.

**Archive.** Every forecast (and history) taken is stored by the fetch thread in the
``ForecastArchive`` (source, quantity, issue time, valid time); a failing archive is logged once
and never stops a cycle. At the first cycle the cache is seeded from the archive (the newest
forecast within ``max_age``, the recorded history), so a restart during an outage keeps the
fallback. ``forecast_skill`` scores archived forecasts per lead time (MAE, RMSE, bias) against
measured values. Touches: threads; IO only through the ports.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pandas as pd
import structlog

from prosumer_daemon.domain.timegrid import QUARTER_HOUR, iso_utc
from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting._common import time_of_day_profile
from prosumer_daemon.forecasting.carbon import CarbonForecaster
from prosumer_daemon.ports import (
    AuditRecord,
    AuditStore,
    ForecastArchive,
    ForecastFetchError,
    ForecastSeries,
    ForecastSource,
)

WEATHER, CARBON = "weather", "carbon"
DAY = timedelta(days=1)
OBSERVED_KEEP = timedelta(days=8)
#: quantities each input must deliver for the plan
REQUIRED = {WEATHER: ("t_amb_c", "ghi_w_per_m2"), CARBON: ("ci_g_per_kwh",)}


@dataclass(frozen=True)
class SourcePolicy:
    """How one input uses its source (module docstring). ``history_every``: how often the
    source's recent history is read (sources with ``history`` only)."""

    refresh: timedelta
    max_age: timedelta
    fetch_deadline_s: float = 20.0
    history_every: timedelta | None = None
    profile_days: int = 3
    climatology_days: int = 7
    fallback_value: float | None = None

    def __post_init__(self):
        if self.refresh <= timedelta(0) or self.max_age <= timedelta(0):
            raise InputError("forecast source refresh and max_age must be positive")


@dataclass
class _Outcome:
    started_utc: datetime
    series: ForecastSeries | None = None
    error: Exception | None = None
    history: ForecastSeries | None = None
    history_error: Exception | None = None
    archived: int = 0
    archive_error: str = ""


@dataclass
class _Input:
    """One input and its source: cache, schedule and state."""

    name: str
    source: ForecastSource
    policy: SourcePolicy
    last: ForecastSeries | None = None
    last_ok_utc: datetime | None = None
    next_try_utc: datetime | None = None
    pending: Future | None = None
    problem: str = ""
    observed: dict[datetime, float] = field(default_factory=dict)
    history_at: datetime | None = None
    lost: bool = False
    degraded: bool = False
    using: str = ""
    fetches: int = 0
    failures: int = 0
    last_fetch_utc: datetime | None = None

    def due(self, t0: datetime) -> bool:
        if self.pending is not None:
            return False
        if self.next_try_utc is not None and t0 < self.next_try_utc:
            return False
        if self.last is None or self.problem or self.last_ok_utc is None:
            return True
        return t0 - self.last_ok_utc >= self.policy.refresh

    def age(self, t0: datetime) -> timedelta | None:
        return None if self.last is None else max(timedelta(0), t0 - self.last.issued_utc)


def _background(fn: Callable, *args) -> Future:
    """``fn(*args)`` in a daemon thread (a hung service never keeps the process alive)."""
    fut: Future = Future()

    def run():
        if not fut.set_running_or_notify_cancel():
            return
        try:
            fut.set_result(fn(*args))
        except BaseException as err:  # noqa: BLE001 — handed to the cycle
            fut.set_exception(err)

    threading.Thread(target=run, name="forecast-fetch", daemon=True).start()
    return fut


def _problem(err: BaseException) -> str:
    kind = getattr(err, "kind", None) or type(err).__name__
    return f"{kind}: {err}"


class ForecastInputs:
    """The weather and carbon inputs of the cycle (module docstring). ``sources``: input name
    (``weather``, ``carbon``) → (source, policy)."""

    def __init__(self, sources: Mapping[str, tuple[ForecastSource, SourcePolicy]], *,
                 archive: ForecastArchive | None = None, fetch_budget_s: float = 10.0,
                 fetch_horizon_h: float = 48.0, logger=None):
        missing = [k for k in (WEATHER, CARBON) if k not in sources]
        if missing:
            raise InputError(f"forecast inputs: no source for {', '.join(missing)}")
        self.inputs = {k: _Input(k, s, p) for k, (s, p) in sources.items()}
        # ``table`` runs in the cycle's forecast worker; a timed-out one may still be inside
        # when the next cycle calls again: one at a time
        self._lock = threading.Lock()
        self.archive = archive
        self.fetch_budget_s, self.fetch_horizon_h = float(fetch_budget_s), float(fetch_horizon_h)
        self.log = logger if logger is not None else structlog.get_logger(
            "prosumer_daemon.forecast_sources")
        self._seeded = False
        self._archive_problem = ""
        self._status: dict[str, dict] = {}
        self._by_t0: dict[datetime, dict] = {}

    # --- refresh: start due fetches, wait at most the budget, take what came back ---------

    def refresh(self, t0: datetime) -> None:
        if not self._seeded:
            self._seeded = True
            self._seed(t0)
        for inp in self.inputs.values():
            if inp.due(t0):
                inp.fetches += 1
                inp.last_fetch_utc = t0
                want_history = (inp.policy.history_every is not None
                                and hasattr(inp.source, "history")
                                and (inp.history_at is None
                                     or t0 - inp.history_at >= inp.policy.history_every))
                inp.pending = _background(self._job, inp.source, inp.policy, t0, want_history)
        pending = [i.pending for i in self.inputs.values() if i.pending is not None]
        if pending:
            wait_futures(pending, timeout=self.fetch_budget_s)
        for inp in self.inputs.values():
            if inp.pending is None:
                continue
            if inp.pending.done():
                self._take(inp, t0)
            else:
                inp.problem = (f"slow: no answer within the cycle's {self.fetch_budget_s:g}-s "
                               "budget (taken later if it comes)")

    def _job(self, source: ForecastSource, policy: SourcePolicy, t0: datetime,
             want_history: bool) -> _Outcome:
        """The fetch thread: forecast, history, archive — errors kept in the outcome."""
        import time

        t_end = time.monotonic() + policy.fetch_deadline_s
        out = _Outcome(t0)
        try:
            out.series = source.fetch(t0, self.fetch_horizon_h, t0, policy.fetch_deadline_s)
        except Exception as err:  # noqa: BLE001 — a port should raise ForecastFetchError
            out.error = err
        if want_history:
            try:
                out.history = source.history(t0, max(0.5, t_end - time.monotonic()))
            except Exception as err:  # noqa: BLE001
                out.history_error = err
        if self.archive is not None:
            try:
                for s in (out.series, out.history):
                    if s is not None:
                        out.archived += self.archive.store(s)
            except Exception as err:  # noqa: BLE001 — the archive never stops a cycle
                out.archive_error = f"{type(err).__name__}: {err}"
        return out

    def _take(self, inp: _Input, t0: datetime) -> None:
        fut, inp.pending = inp.pending, None
        try:
            out: _Outcome = fut.result()
        except Exception as err:  # noqa: BLE001 — _job catches everything; belt and braces
            out = _Outcome(t0, error=err)
        if out.series is not None:
            inp.last, inp.last_ok_utc = out.series, out.started_utc
            inp.problem, inp.next_try_utc = "", None
            s = out.series
            if inp.name == CARBON:  # the first hour of a forecast as a recorded value
                for t, v in zip(s.valid_utc[:4], s.values.get("ci_g_per_kwh", ()), strict=False):
                    inp.observed.setdefault(t, v)
        else:
            err = out.error or ForecastFetchError("no answer", "error")
            inp.failures += 1
            inp.problem = _problem(err)
            after = getattr(err, "retry_after_s", None)
            if after is not None and math.isfinite(after) and after > 0:
                inp.next_try_utc = t0 + timedelta(seconds=math.ceil(after))
        if out.history is not None:
            inp.history_at = out.started_utc
            h = out.history
            inp.observed.update(zip(h.valid_utc, h.values.get("ci_g_per_kwh", ()), strict=False))
        elif out.history_error is not None:
            self.log.info("forecast_history_failed", source=f"forecast:{inp.name}",
                          service=inp.source.name, problem=_problem(out.history_error))
        if inp.observed:
            keep = t0 - OBSERVED_KEEP
            inp.observed = {t: v for t, v in inp.observed.items() if t >= keep}
        self._archive_state(out.archive_error)

    def _archive_state(self, problem: str) -> None:
        if problem and not self._archive_problem:
            self.log.warning("source_lost", source="forecast_archive", problem=problem)
        elif not problem and self._archive_problem:
            self.log.info("source_recovered", source="forecast_archive")
        self._archive_problem = problem

    def _seed(self, t0: datetime) -> None:
        """The cache from the archive (module docstring); a failing archive is logged."""
        if self.archive is None:
            return
        try:
            for inp in self.inputs.values():
                since = t0 - inp.policy.max_age
                # only this input's quantities: two inputs may share a source name (one table)
                wanted = set(inp.source.quantities)
                rows = [r for r in self.archive.rows(since, t0 + 7 * DAY, inp.source.name)
                        if since <= r[2] <= t0 and r[1] in wanted]
                if rows and inp.last is None:
                    issued = max(r[2] for r in rows)
                    vals: dict[str, dict[datetime, float]] = {}
                    for _, q, iss, valid, v in rows:
                        if iss == issued:
                            vals.setdefault(q, {})[valid] = v
                    times = sorted(set.intersection(*(set(c) for c in vals.values())))
                    inp.last = ForecastSeries(inp.source.name, issued, tuple(times),
                                              {q: tuple(c[t] for t in times)
                                               for q, c in vals.items()}, {}, "forecast", issued)
                    inp.last_ok_utc = issued
                if inp.name == CARBON:
                    for _, q, _iss, valid, v in self.archive.rows(
                            t0 - OBSERVED_KEEP, t0, inp.source.name, kind="observed"):
                        if q == "ci_g_per_kwh":
                            inp.observed[valid] = v
            self._archive_state("")
        except Exception as err:  # noqa: BLE001
            self._archive_state(f"seed: {type(err).__name__}: {err}")

    # --- the table ---------------------------------------------------------------------------

    def table(self, t0: datetime, n: int, history=None) -> pd.DataFrame:
        """The inputs for ``[t0, t0 + n·15 min)`` (module docstring). ``history``: the cycle's
        ``forecasting.builder.History`` (the weather climatology reads it). InputError when an
        input has nothing at all (no forecast, no climatology / history, no constant)."""
        with self._lock:
            return self._table(t0.astimezone(UTC), n, history)

    def _table(self, t0: datetime, n: int, history) -> pd.DataFrame:
        self.refresh(t0)
        idx = pd.date_range(t0, periods=n, freq=QUARTER_HOUR)
        frames = []
        for inp in self.inputs.values():
            if inp.name == WEATHER:
                frame, using, degraded = self._weather(inp, t0, idx, history)
            else:
                frame, using, degraded = self._carbon(inp, t0, idx)
            frames.append(frame)
            self._assess(inp, t0, using, degraded)
        out = pd.concat(frames, axis=1)
        out.index = idx
        return out

    def _weather(self, inp: _Input, t0: datetime, idx: pd.DatetimeIndex, history):
        age = inp.age(t0)
        if inp.last is not None and age <= inp.policy.max_age:
            cols, shifted = {}, 0
            for q in inp.last.values:
                if q not in inp.source.quantities:
                    continue
                cols[q], k = _lookup(inp.last, q, idx, shifts=(0, 1, 2))
                shifted = max(shifted, k)
            frame = pd.DataFrame(cols, index=idx)
            need = [q for q in REQUIRED[WEATHER] if q not in frame]
            if need:
                raise InputError(f"weather source {inp.source.name} gives no {need}")
            gap = frame[list(REQUIRED[WEATHER])].isna().any(axis=1).to_numpy()
            using = "forecast issued " + iso_utc(inp.last.issued_utc)
            if shifted:
                using += f", shifted by {shifted} d beyond its end"
            if gap.any():
                clim = climatology(history, t0, idx, inp.policy.climatology_days)
                for q in REQUIRED[WEATHER]:
                    frame.loc[gap, q] = clim[q].to_numpy()[gap]
                frame = frame.dropna(axis=1)
                using += f", climatology for the last {gap.sum() / 4:g} h"
            return frame, using, False
        frame = climatology(history, t0, idx, inp.policy.climatology_days)
        why = (f"no forecast younger than {_h(inp.policy.max_age):g} h" if inp.last is not None
               else "no forecast yet")
        return frame, (f"climatology of the last {inp.policy.climatology_days} d of the "
                       f"historian ({why})"), True

    def _carbon(self, inp: _Input, t0: datetime, idx: pd.DatetimeIndex):
        age = inp.age(t0)
        n = len(idx)
        if inp.last is not None and age <= inp.policy.max_age:
            ci, _ = _lookup(inp.last, "ci_g_per_kwh", idx, shifts=(0,))
            using = "forecast issued " + iso_utc(inp.last.issued_utc)
            gap = np.isnan(ci)
            if gap.any():
                rest, how = self._profile(inp, t0, n)
                ci = np.where(gap, rest, ci)
                using += f", {how} for the last {gap.sum() / 4:g} h"
            return pd.DataFrame({"ci_g_per_kwh": ci}, index=idx), using, False
        ci, how = self._profile(inp, t0, n)
        why = (f"no forecast younger than {_h(inp.policy.max_age):g} h" if inp.last is not None
               else "no forecast yet")
        return pd.DataFrame({"ci_g_per_kwh": ci}, index=idx), f"{how} ({why})", True

    def _profile(self, inp: _Input, t0: datetime, n: int) -> tuple[np.ndarray, str]:
        """Carbon from the recorded intensity (module docstring)."""
        obs = {t: v for t, v in inp.observed.items() if t < t0}
        if obs:
            first = min(obs)
            grid = pd.date_range(first, t0 - QUARTER_HOUR, freq=QUARTER_HOUR)
            series = pd.Series(obs, dtype=float).reindex(grid)
            days = min(inp.policy.profile_days, int((t0 - first) / DAY))
            if days >= 1:
                values = CarbonForecaster(mode="history", profile_days=days).forecast(
                    t0, series, n)
                return values, f"history profile of {days} d + persistence"
            last = series.dropna()
            return (np.full(n, float(last.iloc[-1])),
                    f"persistence of the value recorded at {iso_utc(last.index[-1])}")
        if inp.policy.fallback_value is not None:
            return (np.full(n, float(inp.policy.fallback_value)),
                    f"constant {inp.policy.fallback_value:g} g/kWh (fallback_ci_g_per_kwh)")
        raise InputError(f"carbon intensity: no forecast from {inp.source.name} within "
                         f"{_h(inp.policy.max_age):g} h and no recorded history to fall back on"
                         f" ({inp.problem or 'not fetched yet'})")

    # --- state, logged once per change ----------------------------------------------------

    def _assess(self, inp: _Input, t0: datetime, using: str, degraded: bool) -> None:
        key = f"forecast:{inp.name}"
        if inp.problem and not inp.lost:
            self.log.warning("source_lost", source=key, service=inp.source.name,
                             problem=inp.problem, using=using)
            inp.lost = True
        if degraded and not inp.degraded:
            self.log.warning("source_degraded", source=key, service=inp.source.name,
                             problem=inp.problem or "no forecast", using=using,
                             max_age_h=_h(inp.policy.max_age))
            inp.degraded = True
        if not inp.problem and not degraded and (inp.lost or inp.degraded):
            self.log.info("source_recovered", source=key, service=inp.source.name,
                          issued_utc=iso_utc(inp.last.issued_utc) if inp.last else None)
            inp.lost = inp.degraded = False
        inp.using = using
        age = inp.age(t0)
        st = {
            "service": inp.source.name,
            "state": "degraded" if degraded else "stale" if inp.problem else "ok",
            "using": using,
            "issued_utc": iso_utc(inp.last.issued_utc) if inp.last else None,
            "age_h": None if age is None else round(age / timedelta(hours=1), 3),
            "max_age_h": _h(inp.policy.max_age),
            "refresh_min": inp.policy.refresh / timedelta(minutes=1),
            "horizon_h": (None if inp.last is None or not inp.last.valid_utc
                          else round((inp.last.end_utc - max(t0, inp.last.valid_utc[0]))
                                     / timedelta(hours=1), 2)),
            "last_fetch_utc": iso_utc(inp.last_fetch_utc) if inp.last_fetch_utc else None,
            "next_try_utc": iso_utc(inp.next_try_utc) if inp.next_try_utc else None,
            "fetches": inp.fetches, "failures": inp.failures,
            "problem": inp.problem or None,
        }
        self._status[inp.name] = st
        self._by_t0[t0] = {k: dict(v) for k, v in self._status.items()}
        while len(self._by_t0) > 200:
            self._by_t0.pop(next(iter(self._by_t0)))

    def status(self) -> dict[str, dict]:
        """Per input: service, state (ok/stale/degraded), what is used, issue time, age,
        limits, last fetch, problem — the ``forecast_sources`` entry of ``status.json``."""
        out = {k: dict(v) for k, v in self._status.items()}
        if self._archive_problem:
            out["archive"] = {"state": "failed", "problem": self._archive_problem}
        return out

    def degraded_inputs(self, t0: datetime | None = None) -> dict[str, str]:
        """Input → why it is degraded (what the plan used instead), for the cycle at ``t0``
        (default: the latest)."""
        st = self._status if t0 is None else self._by_t0.get(t0.astimezone(UTC), {})
        return {k: v["using"] for k, v in st.items() if v.get("state") == "degraded"}

    def record_for(self, t0: datetime) -> dict | None:
        """What the cycle at ``t0`` planned on (for its audit record)."""
        st = self._by_t0.get(t0.astimezone(UTC))
        if st is None:
            return None
        return {"sources": st, "degraded": {k: v["using"] for k, v in st.items()
                                            if v.get("state") == "degraded"}}

    def close(self) -> None:
        for inp in self.inputs.values():
            closer = getattr(inp.source, "close", None)
            if closer is not None:
                closer()


def plan_level(level: str, degraded: Mapping[str, str]) -> str:
    """The cycle's level with its degraded inputs: ``mpc`` or
    ``mpc (degraded inputs: carbon, weather)``."""
    return level if not degraded else f"{level} (degraded inputs: {', '.join(sorted(degraded))})"


class AnnotatedAudit:
    """An ``AuditStore`` that adds to each cycle record what its forecasts were made of
    (``forecast_inputs``: per input state and what was used, the degraded ones) — the cycle
    itself knows only the table it got. Everything else is the wrapped store's."""

    def __init__(self, inner: AuditStore, inputs: ForecastInputs):
        self.inner, self.inputs = inner, inputs

    def append(self, record: AuditRecord) -> None:
        payload = dict(record.payload)
        if "forecast_inputs" not in payload:
            payload["forecast_inputs"] = self.inputs.record_for(record.t_utc)
        self.inner.append(AuditRecord(record.cycle_id, record.t_utc, payload))

    def last(self, n: int = 1) -> list[AuditRecord]:
        return self.inner.last(n)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


# --- pure helpers --------------------------------------------------------------------------


def _h(td: timedelta) -> float:
    return td / timedelta(hours=1)


def _lookup(series: ForecastSeries, q: str, idx: pd.DatetimeIndex, shifts=(0,)
            ) -> tuple[np.ndarray, int]:
    """``q`` of ``series`` at each time of ``idx``, else at the same time ``k`` days earlier
    (k in ``shifts``, first found); NaN where none. Returns the values and the largest k used."""
    values = dict(zip(series.valid_utc, series.values[q], strict=True))
    out = np.full(len(idx), np.nan)
    used = 0
    for i, ts in enumerate(idx):
        t = ts.to_pydatetime()
        for k in shifts:
            v = values.get(t - k * DAY)
            if v is not None:
                out[i] = v
                used = max(used, k)
                break
    return out, used


def climatology(history, t0: datetime, idx: pd.DatetimeIndex, days: int) -> pd.DataFrame:
    """The weather climatology (module docstring) from the cycle's ``History``: the mean of
    each time of day over the last ``days`` days before ``t0``; missing times of day are
    interpolated around the clock. InputError when a quantity was never measured."""
    steps = 96
    cols = {}
    for q in REQUIRED[WEATHER]:
        if history is None:
            raise InputError("weather climatology: no historian history")
        s = history.before(t0, q)
        s = s[s.index >= pd.Timestamp(t0) - days * DAY].dropna()
        if s.empty:
            raise InputError(f"weather climatology: no {q} measured in the last {days} d before "
                             f"{iso_utc(t0)}")
        prof = pd.Series(time_of_day_profile(s, pd.Timestamp(t0), days))
        tiled = pd.concat([prof, prof, prof], ignore_index=True).interpolate(limit_direction="both")
        prof = tiled.iloc[steps:2 * steps].to_numpy(float)
        cols[q] = prof[np.arange(len(idx)) % steps]
    cols["ghi_w_per_m2"] = np.maximum(cols["ghi_w_per_m2"], 0.0)
    return pd.DataFrame(cols, index=idx)


def forecast_skill(rows, measured: Mapping[str, Mapping[datetime, float]],
                   lead_step_h: float = 1.0, max_lead_h: float = 48.0) -> list[dict]:
    """MAE, RMSE and bias of archived forecasts per (source, quantity, lead time) against
    ``measured`` (quantity → 15-min interval start → value). ``rows``: (source, quantity,
    issued_utc, valid_utc, value) as ``ForecastArchive.rows`` gives them; lead = valid −
    issued, in bins of ``lead_step_h`` (``lead_h`` is the bin's start). Pairs without a
    measurement are left out; bins without pairs do not appear."""
    acc: dict[tuple[str, str, float], list[float]] = {}
    for source, q, issued, valid, value in rows:
        m = measured.get(q, {}).get(valid)
        if m is None or not math.isfinite(m):
            continue
        lead_h = (valid - issued) / timedelta(hours=1)
        if lead_h < 0 or lead_h >= max_lead_h:
            continue
        b = math.floor(lead_h / lead_step_h) * lead_step_h
        acc.setdefault((source, q, b), []).append(value - m)
    out = []
    for (source, q, b), errs in sorted(acc.items()):
        e = np.asarray(errs)
        out.append({"source": source, "quantity": q, "lead_h": b, "n": int(e.size),
                    "mae": float(np.mean(np.abs(e))), "rmse": float(np.sqrt(np.mean(e ** 2))),
                    "bias": float(np.mean(e))})
    return out
