"""Grid carbon intensity from the Electricity Maps API v3, plain HTTP JSON with httpx.

The format is Electricity Maps' documented one (API reference:
https://portal.electricitymaps.com/developer-hub/api/reference, formerly
https://static.electricitymap.org/api/docs/): every request carries the token in the
``auth-token`` header; ``zone`` names the zone (e.g. ``CH``), ``emissionFactorType`` is
``lifecycle`` (the default, life-cycle emissions: what the shipped 2021 scenario data are) or
``direct`` (operational only).

* ``GET /v3/carbon-intensity/forecast?zone=CH&emissionFactorType=lifecycle`` →
  ``{"zone": "CH", "forecast": [{"carbonIntensity": 104, "datetime": "2021-11-15T12:00:00.000Z"},
  …], "updatedAt": "2021-11-15T11:48:13.000Z"}`` — hourly values (gCO₂eq/kWh), each for the hour
  *starting* at ``datetime``; ``updatedAt`` is when the forecast was made (our ``issued_utc``);
* ``GET /v3/carbon-intensity/history?zone=CH&emissionFactorType=lifecycle`` →
  ``{"zone": "CH", "history": [{"zone": "CH", "carbonIntensity": 97, "datetime": "…Z",
  "updatedAt": "…", "createdAt": "…", "emissionFactorType": "lifecycle", "isEstimated": false,
  "estimationMethod": null}, …]}`` — the last 24 hours (the fallback's memory);
* errors: 401 (missing/expired token), 403 (zone or endpoint not in the plan), 429 with
  ``Retry-After``; the body is ``{"message": "…"}`` or ``{"error": "…"}``.

Validation: the zone must be the configured one, each ``datetime`` ISO 8601 with an offset
(``Z``), strictly increasing on a 15- or 60-min step, each ``carbonIntensity`` a finite number
in [0, 2000] gCO₂eq/kWh; an ``emissionFactorType`` or a ``unit`` in the answer must be the
requested one / ``gCO2eq/kWh``. Values become quarter hours by holding each hour (exact).
A forecast shorter than ``min_horizon_h`` from the start is an error (``horizon``).

The token is read from ``token_file`` (a systemd credential, ``LoadCredential=``) at each call,
so a rotated credential is used without a restart; it is never logged, never put in a URL and
never in an error text (an answer that echoes it is scrubbed). Touches: the network, the token
file.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

from adapters.forecast.http import JsonHttp
from adapters.forecast.series import (
    QUARTER,
    check_times,
    covered_run,
    floor_quarter,
    hold_means,
    parse_time,
)
from prosumer_daemon.ports import ForecastFetchError, ForecastSeries

DEFAULT_URL = "https://api.electricitymap.org"
UNIT = "gCO2eq/kWh"
CI_MAX_G_PER_KWH = 2000.0


class ElectricityMapsCarbon:
    """``ForecastSource`` for the carbon intensity, with ``history`` (module docstring)."""

    quantities = ("ci_g_per_kwh",)

    def __init__(self, zone: str, token_file: str | Path, *, base_url: str = DEFAULT_URL,
                 emission_factor_type: str = "lifecycle", timeout_s: float = 5.0,
                 retries: int = 2, backoff_s: float = 0.5, min_horizon_h: float = 1.0,
                 name: str = "electricity-maps", transport=None):
        if emission_factor_type not in ("lifecycle", "direct"):
            raise ValueError(f"electricity-maps: emission_factor_type {emission_factor_type!r}"
                             " must be lifecycle or direct")
        self.name, self.zone = name, zone
        self.token_file = Path(token_file)
        self.emission_factor_type = emission_factor_type
        self.min_horizon_h = float(min_horizon_h)
        self.http = JsonHttp(base_url, "electricity-maps", timeout_s=timeout_s,
                             retries=retries, backoff_s=backoff_s, transport=transport)

    def close(self) -> None:
        self.http.close()

    def _token(self) -> str:
        try:
            token = self.token_file.read_text(encoding="utf-8").strip()
        except OSError as err:
            raise ForecastFetchError(f"electricity-maps: cannot read the token file "
                                     f"{self.token_file} ({type(err).__name__})",
                                     "unauthorized") from None
        if not token:
            raise ForecastFetchError(f"electricity-maps: the token file {self.token_file} is "
                                     "empty", "unauthorized")
        return token

    def _get(self, endpoint: str, deadline_s: float) -> dict:
        token = self._token()
        try:
            return self.http.get_json(
                f"/v3/carbon-intensity/{endpoint}",
                {"zone": self.zone, "emissionFactorType": self.emission_factor_type},
                headers={"auth-token": token}, deadline_s=deadline_s)
        except ForecastFetchError as err:
            text = str(err)
            if token in text:  # a server that echoes the token: never pass it on
                raise ForecastFetchError(text.replace(token, "***"), err.kind,
                                         err.retry_after_s) from None
            raise

    def fetch(self, start_utc: datetime, horizon_h: float, now_utc: datetime,
              deadline_s: float) -> ForecastSeries:
        doc = self._get("forecast", deadline_s)
        self._check_zone(doc)
        times, values = self._points(doc, "forecast")
        start = floor_quarter(start_utc)
        n = int(math.ceil(horizon_h * 4))
        col = hold_means(times, values, self._step(times, "forecast"), "start")
        run = covered_run(start, n, {"ci_g_per_kwh": col})
        if len(run) < self.min_horizon_h * 4:
            last = times[-1].isoformat() if times else "—"
            raise ForecastFetchError(
                f"electricity-maps: the forecast covers {len(run) / 4:g} h from "
                f"{start.isoformat()} (last value {last}), at least {self.min_horizon_h:g} h "
                "needed", "horizon")
        issued = now_utc.astimezone(UTC)
        if doc.get("updatedAt") is not None:
            issued = parse_time(doc["updatedAt"], "electricity-maps forecast.updatedAt",
                                naive_is_utc=False)
        return ForecastSeries(self.name, issued, tuple(run),
                              {"ci_g_per_kwh": tuple(col[t] for t in run)},
                              {"ci_g_per_kwh": UNIT}, "forecast", now_utc.astimezone(UTC))

    def history(self, now_utc: datetime, deadline_s: float) -> ForecastSeries:
        """The last 24 h as observed (``kind="observed"``), quarter hours up to ``now_utc``."""
        doc = self._get("history", deadline_s)
        self._check_zone(doc)
        times, values = self._points(doc, "history")
        col = hold_means(times, values, self._history_step(times), "start")
        keep = sorted(t for t in col if t < now_utc)
        return ForecastSeries(self.name, now_utc.astimezone(UTC), tuple(keep),
                              {"ci_g_per_kwh": tuple(col[t] for t in keep)},
                              {"ci_g_per_kwh": UNIT}, "observed", now_utc.astimezone(UTC))

    # --- validation ------------------------------------------------------------------------

    def _check_zone(self, doc: dict) -> None:
        zone = doc.get("zone")
        if zone is not None and zone != self.zone:
            raise ForecastFetchError(f"electricity-maps: the answer is for zone {zone!r}, "
                                     f"asked for {self.zone!r}", "malformed")

    @staticmethod
    def _step(times, what: str) -> int:
        return check_times(times, f"electricity-maps {what}.datetime", (60, 15))

    def _points(self, doc: dict, key: str) -> tuple[list[datetime], list[float]]:
        rows = doc.get(key)
        if not isinstance(rows, list):
            raise ForecastFetchError(f"electricity-maps: the answer has no {key!r} array",
                                     "malformed")
        times, values = [], []
        for i, row in enumerate(rows):
            where = f"electricity-maps {key}[{i}]"
            if not isinstance(row, dict):
                raise ForecastFetchError(f"{where} is {type(row).__name__}, expected an object",
                                         "malformed")
            eft = row.get("emissionFactorType")
            if eft is not None and eft != self.emission_factor_type:
                raise ForecastFetchError(f"{where}.emissionFactorType is {eft!r}, asked for "
                                         f"{self.emission_factor_type!r}", "units")
            unit = row.get("unit", doc.get("unit"))
            if unit is not None and unit != UNIT:
                raise ForecastFetchError(f"{where}: unit {unit!r}, expected {UNIT!r}", "units")
            v = row.get("carbonIntensity")
            if v is None and key == "history":
                continue  # a gap in the recent history (the zone's source was down)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ForecastFetchError(f"{where}.carbonIntensity is {v!r}, not a finite "
                                         "number", "malformed")
            if not 0.0 <= v <= CI_MAX_G_PER_KWH:
                raise ForecastFetchError(f"{where}.carbonIntensity is {v:g}, outside [0, "
                                         f"{CI_MAX_G_PER_KWH:g}] {UNIT} (wrong unit?)", "units")
            times.append(parse_time(row.get("datetime"), f"{where}.datetime",
                                    naive_is_utc=False))
            values.append(float(v))
        if not times:
            raise ForecastFetchError(f"electricity-maps: the {key!r} array is empty", "horizon")
        return times, values

    @staticmethod
    def _history_step(times: list[datetime]) -> int:
        """The step of the history, which may have gaps (skipped nulls): increasing times on
        the 15-min grid, the smallest difference 15 or 60 min."""
        for i, (a, b) in enumerate(zip(times, times[1:], strict=False)):
            if b <= a:
                raise ForecastFetchError(f"electricity-maps history[{i + 1}].datetime "
                                         f"{b.isoformat()}: times are not increasing",
                                         "malformed")
        if any(t.minute % 15 or t.second for t in times):
            raise ForecastFetchError("electricity-maps history.datetime: a time is not on the "
                                     "15-min grid", "malformed")
        if len(times) < 2:
            return 60
        step = min(b - a for a, b in zip(times, times[1:], strict=False))
        minutes = int(step / QUARTER) * 15
        if minutes not in (15, 60) and step % (4 * QUARTER):
            raise ForecastFetchError(f"electricity-maps history.datetime: step {step}, "
                                     "expected 15 or 60 min", "malformed")
        return 15 if minutes == 15 else 60
