"""Weather from the Open-Meteo forecast API (``GET /v1/forecast``), plain HTTP JSON with httpx.

The format is Open-Meteo's documented one (https://open-meteo.com/en/docs, "API Response"):
the request names ``latitude``, ``longitude``, ``timezone=UTC``, the variables per block
(``minutely_15=…``, ``hourly=…``), the window (``start_minutely_15``/``end_minutely_15``,
``start_hour``/``end_hour`` as ``yyyy-mm-ddThh:mm``) and, for ``global_tilted_irradiance``, one
plane's ``tilt`` (0° horizontal … 90° vertical) and ``azimuth`` (0° south, −90° east, 90° west);
the answer is a JSON object with ``utc_offset_seconds``, ``timezone``, and per block a
``time`` array (ISO 8601 without offset, in the requested time zone) and one array per variable
(numbers or ``null``), with the units in ``minutely_15_units`` / ``hourly_units``
(``time: "iso8601"``, ``temperature_2m: "°C"``, radiation ``"W/m²"``). Errors are
``{"error": true, "reason": "…"}`` with HTTP 400 (and 429 for the rate limit).

Variables and how they become ours (``adapters.forecast.series``):

=================================  ===================  ==========================================
Open-Meteo                         ours                 kind
=================================  ===================  ==========================================
``temperature_2m`` (°C)            ``t_amb_c``          instant → quarter-hour mean by the line
``shortwave_radiation`` (W/m²)     ``ghi_w_per_m2``     preceding-interval mean → held
``direct_normal_irradiance``       ``dni_w_per_m2``     preceding-interval mean → held
``diffuse_radiation``              ``dhi_w_per_m2``     preceding-interval mean → held
``global_tilted_irradiance``       ``gti_w_per_m2.<a>`` per PV array ``a`` (its tilt/azimuth)
=================================  ===================  ==========================================

Resolution (``resolution``): ``auto`` asks for both blocks in one request and takes the
15-minutely values where the model gives them (Central Europe and North America have native
15-min models; elsewhere Open-Meteo interpolates), the hourly ones resampled exactly elsewhere;
``minutely_15`` or ``hourly`` ask for that block only. ``tilt``/``azimuth`` are per request, so
each further PV array costs one more request (``global_tilted_irradiance`` only).

Validation: ``utc_offset_seconds`` must be 0, each unit must be the expected one (a
``temperature_unit`` other than Celsius is refused, so is any changed label), times strictly
increasing on a 15/60-min step, one value per time, finite numbers; temperatures outside
[−60, 60] °C and irradiance above 1500 W/m² are refused as implausible (a wrong unit); negative
irradiance (Open-Meteo's GTI can dip below 0 at low sun, open-meteo/open-meteo#1355) counts as 0.
Trailing ``null`` (beyond the model's reach) shortens the forecast: the series ends at the first
quarter hour some quantity lacks, and fewer than ``min_horizon_h`` hours from the start is an
error (``horizon``). The answer carries no model-run time, so ``issued_utc`` is the fetch time.
Touches: the network (httpx).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from adapters.forecast.http import JsonHttp
from adapters.forecast.series import (
    QUARTER,
    check_times,
    covered_run,
    floor_quarter,
    hold_means,
    interpolate_instants,
    numbers,
    parse_time,
)
from prosumer_daemon.ports import ForecastFetchError, ForecastSeries

DEFAULT_URL = "https://api.open-meteo.com"
#: Open-Meteo variable → (our quantity, expected unit, "instant" or "mean")
VARIABLES = {
    "temperature_2m": ("t_amb_c", "°C", "instant"),
    "shortwave_radiation": ("ghi_w_per_m2", "W/m²", "mean"),
    "direct_normal_irradiance": ("dni_w_per_m2", "W/m²", "mean"),
    "diffuse_radiation": ("dhi_w_per_m2", "W/m²", "mean"),
}
GTI = "global_tilted_irradiance"
T_RANGE_C = (-60.0, 60.0)
IRRADIANCE_MAX_W_PER_M2 = 1500.0


@dataclass(frozen=True)
class PvArray:
    """One PV plane for ``global_tilted_irradiance``: Open-Meteo's angles (tilt 0° horizontal,
    azimuth 0° south, −90° east, 90° west)."""

    name: str
    tilt_deg: float
    azimuth_deg: float


class OpenMeteoWeather:
    """``ForecastSource`` for the weather (module docstring)."""

    quantities = ("t_amb_c", "ghi_w_per_m2", "dni_w_per_m2", "dhi_w_per_m2")

    def __init__(self, latitude: float, longitude: float, *, base_url: str = DEFAULT_URL,
                 arrays: Sequence[PvArray] = (), resolution: str = "auto",
                 models: str | None = None, timeout_s: float = 5.0, retries: int = 2,
                 backoff_s: float = 0.5, min_horizon_h: float = 1.0,
                 name: str = "open-meteo", transport=None):
        if not (-90 <= latitude <= 90 and -180 <= longitude <= 180):
            raise ValueError(f"open-meteo: latitude/longitude {latitude}, {longitude} out of range")
        if resolution not in ("auto", "minutely_15", "hourly"):
            raise ValueError(f"open-meteo: resolution {resolution!r} must be auto, minutely_15 "
                             "or hourly")
        self.name = name
        self.latitude, self.longitude = float(latitude), float(longitude)
        self.arrays = tuple(arrays)
        self.resolution, self.models = resolution, models
        self.min_horizon_h = float(min_horizon_h)
        self.quantities = (*OpenMeteoWeather.quantities,
                           *(f"gti_w_per_m2.{a.name}" for a in self.arrays))
        self.http = JsonHttp(base_url, "open-meteo", timeout_s=timeout_s, retries=retries,
                             backoff_s=backoff_s, transport=transport)

    def close(self) -> None:
        self.http.close()

    # --- the request -------------------------------------------------------------------

    def _blocks(self) -> tuple[str, ...]:
        return ("minutely_15", "hourly") if self.resolution == "auto" else (self.resolution,)

    def params(self, start: datetime, end: datetime, variables: Sequence[str],
               array: PvArray | None) -> dict:
        """The query of one request for ``[start, end)`` (UTC)."""
        fmt = "%Y-%m-%dT%H:%M"
        p: dict = {"latitude": f"{self.latitude:.4f}", "longitude": f"{self.longitude:.4f}",
                   "timezone": "UTC", "temperature_unit": "celsius"}
        first_hour = start.replace(minute=0)
        last_hour = (end + timedelta(minutes=59)).replace(minute=0)  # the hour ending ≥ end
        for block in self._blocks():
            p[block] = ",".join(variables)
            if block == "minutely_15":
                p["start_minutely_15"], p["end_minutely_15"] = f"{start:{fmt}}", f"{end:{fmt}}"
            else:
                p["start_hour"], p["end_hour"] = f"{first_hour:{fmt}}", f"{last_hour:{fmt}}"
        if array is not None:
            p["tilt"], p["azimuth"] = f"{array.tilt_deg:g}", f"{array.azimuth_deg:g}"
        if self.models:
            p["models"] = self.models
        return p

    def fetch(self, start_utc: datetime, horizon_h: float, now_utc: datetime,
              deadline_s: float) -> ForecastSeries:
        import time

        start = floor_quarter(start_utc)
        n = int(math.ceil(horizon_h * 4))
        end = start + n * QUARTER
        t_end = time.monotonic() + deadline_s
        base_vars = list(VARIABLES) + ([GTI] if self.arrays else [])
        requests = [(base_vars, self.arrays[0] if self.arrays else None)]
        requests += [([GTI], a) for a in self.arrays[1:]]
        columns: dict[str, dict[datetime, float]] = {}
        units: dict[str, str] = {}
        for variables, array in requests:
            doc = self.http.get_json("/v1/forecast", self.params(start, end, variables, array),
                                     deadline_s=max(0.0, t_end - time.monotonic()))
            cols, u = self.parse(doc, variables, array)
            columns.update(cols)
            units.update(u)
        run = covered_run(start, n, columns)
        if len(run) < self.min_horizon_h * 4:
            have = f"{len(run) / 4:g} h" if run else "nothing"
            raise ForecastFetchError(
                f"open-meteo: the answer covers {have} from {start.isoformat()}, at least "
                f"{self.min_horizon_h:g} h needed", "horizon")
        return ForecastSeries(self.name, now_utc.astimezone(UTC), tuple(run),
                              {q: tuple(col[t] for t in run) for q, col in columns.items()},
                              units, "forecast", now_utc.astimezone(UTC))

    # --- the answer ----------------------------------------------------------------------

    def parse(self, doc: dict, variables: Sequence[str], array: PvArray | None
              ) -> tuple[dict[str, dict[datetime, float]], dict[str, str]]:
        """Quarter-hour values per quantity from one answer, validated (module docstring)."""
        if doc.get("error"):
            raise ForecastFetchError(f"open-meteo: {doc.get('reason', 'error')}", "http")
        offset = doc.get("utc_offset_seconds")
        if offset != 0:
            raise ForecastFetchError(
                f"open-meteo: the answer is not in UTC (utc_offset_seconds={offset!r}, "
                f"timezone {doc.get('timezone')!r})", "units")
        per_block: dict[str, dict[str, dict[datetime, float]]] = {}
        units: dict[str, str] = {}
        for block in self._blocks():
            data, block_units = doc.get(block), doc.get(f"{block}_units")
            if data is None and block == "minutely_15" and self.resolution == "auto":
                continue  # no 15-min data for this model: hourly only
            if not isinstance(data, dict) or not isinstance(block_units, dict):
                raise ForecastFetchError(f"open-meteo: the answer has no {block!r} block with "
                                         f"'{block}_units'", "malformed")
            if block_units.get("time") != "iso8601":
                raise ForecastFetchError(f"open-meteo: {block}_units.time is "
                                         f"{block_units.get('time')!r}, expected 'iso8601'",
                                         "units")
            raw = data.get("time")
            if not isinstance(raw, list):
                raise ForecastFetchError(f"open-meteo: {block}.time is missing", "malformed")
            times = [parse_time(x, f"open-meteo {block}.time[{i}]", naive_is_utc=True)
                     for i, x in enumerate(raw)]
            step = check_times(times, f"open-meteo {block}.time",
                               (15,) if block == "minutely_15" else (60,))
            cols = {}
            for var in variables:
                qty, unit, kind = (VARIABLES[var] if var != GTI
                                   else (f"gti_w_per_m2.{array.name}", "W/m²", "mean"))
                got = block_units.get(var)
                if got != unit:
                    raise ForecastFetchError(f"open-meteo: {block}_units.{var} is {got!r}, "
                                             f"expected {unit!r}", "units")
                vals = numbers(data.get(var), len(times), f"open-meteo {block}.{var}")
                vals = self._plausible(vals, var, qty, block, times)
                units[qty] = unit
                cols[qty] = (interpolate_instants(times, vals) if kind == "instant"
                             else hold_means(times, vals, step, "end"))
            per_block[block] = cols
        if not per_block:
            raise ForecastFetchError("open-meteo: the answer has neither 'minutely_15' nor "
                                     "'hourly' data", "malformed")
        merged: dict[str, dict[datetime, float]] = {}
        for block in ("hourly", "minutely_15"):  # 15-min values win where both exist
            for qty, col in per_block.get(block, {}).items():
                merged.setdefault(qty, {}).update(col)
        return merged, units

    @staticmethod
    def _plausible(vals, var, qty, block, times):
        out = []
        for i, v in enumerate(vals):
            if v is not None:
                if qty == "t_amb_c" and not T_RANGE_C[0] <= v <= T_RANGE_C[1]:
                    raise ForecastFetchError(
                        f"open-meteo: {block}.{var}[{i}] at {times[i].isoformat()} is {v:g}, "
                        f"outside [{T_RANGE_C[0]:g}, {T_RANGE_C[1]:g}] °C (wrong unit?)", "units")
                if qty != "t_amb_c":
                    if v > IRRADIANCE_MAX_W_PER_M2:
                        raise ForecastFetchError(
                            f"open-meteo: {block}.{var}[{i}] at {times[i].isoformat()} is "
                            f"{v:g} W/m², above {IRRADIANCE_MAX_W_PER_M2:g} (wrong unit?)",
                            "units")
                    v = max(v, 0.0)
            out.append(v)
        return out
