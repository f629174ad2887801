"""Local Open-Meteo and Electricity Maps servers for the forecast-source tests: real HTTP on
127.0.0.1 (``http.server`` in a thread, port 0), answers in each service's documented format
(see ``adapters/forecast/open_meteo.py`` and ``electricity_maps.py`` for the format and where it
is documented), built from the shipped 2021 reference data moved onto the test's dates.

* ``OpenMeteoServer(inputs)`` serves ``GET /v1/forecast``: ``minutely_15`` and/or ``hourly``
  blocks for the requested ``start_minutely_15``/``end_minutely_15`` and ``start_hour``/
  ``end_hour`` (``timezone=UTC``, naive ISO times, ``*_units``). ``temperature_2m`` is the
  table's value at each time (an instant); radiation the mean of the preceding interval.
  The data set has GHI only: ``direct_normal_irradiance``, ``diffuse_radiation`` and
  ``global_tilted_irradiance`` (per ``tilt``/``azimuth``) are derived from it with a constant
  diffuse fraction (0.5), a simple solar position and an isotropic sky — plausible numbers in
  the right format, not a radiation model.
* ``ElectricityMapsServer(inputs, token)`` serves ``/v3/carbon-intensity/forecast`` (hourly,
  ``horizon_h`` from the hour of ``now``, ``updatedAt`` = ``now``) and ``/history`` (the 24 h
  before), checking the ``auth-token`` header and echoing ``zone``/``emissionFactorType``.

Faults (attribute ``mode``): ``ok``, ``slow`` (``delay_s`` before answering), ``malformed`` (not
JSON), ``wrong_units`` (°F label / ``unit: lbCO2eq/MWh``), ``kelvin`` (temperatures in K with
the °C label), ``partial`` (values only for ``partial_h`` hours, then ``null`` / cut), ``nan``
(a NaN literal in the body), ``expired`` (401), ``rate_limited`` (429 with ``Retry-After``),
``error`` (500). ``stop()`` closes the socket (an outage: connection refused), ``start()``
listens again on the same port. ``requests`` counts answered paths; ``headers`` keeps the last
request's headers (the token must arrive there and only there).
"""

from __future__ import annotations

import json
import math
import threading
import time
from datetime import UTC, datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlparse

import numpy as np
import pandas as pd

Q = timedelta(minutes=15)
H = timedelta(hours=1)
LAT, LON = 50.78, 6.08  # Aachen, where the DWD station of the reference weather is


def _naive(t: datetime) -> str:
    return t.astimezone(UTC).strftime("%Y-%m-%dT%H:%M")


def _zulu(t: datetime) -> str:
    return t.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.000Z")


def cos_zenith(t: datetime, lat: float = LAT, lon: float = LON) -> float:
    """A simple solar position (declination, equation of time ignored): cos of the zenith."""
    doy = t.timetuple().tm_yday
    decl = math.radians(23.45) * math.sin(2 * math.pi * (284 + doy) / 365)
    solar_h = t.hour + t.minute / 60 + lon / 15
    ha = math.radians(15 * (solar_h - 12))
    la = math.radians(lat)
    return math.sin(la) * math.sin(decl) + math.cos(la) * math.cos(decl) * math.cos(ha)


class _Base:
    """A threaded HTTP server on 127.0.0.1 with the fault modes of the module docstring."""

    def __init__(self):
        self.mode, self.delay_s, self.partial_h, self.retry_after_s = "ok", 0.0, 6.0, 3600
        self.requests: list[str] = []
        self.queries: list[dict[str, str]] = []
        self.headers: dict[str, str] = {}
        self.port = 0
        self._httpd: ThreadingHTTPServer | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self):
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                return

            def do_GET(self):  # noqa: N802 — http.server's name
                u = urlparse(self.path)
                owner.headers = dict(self.headers.items())
                q = {k: v[0] for k, v in parse_qs(u.query).items()}
                owner.queries.append(q)
                status, body, extra = owner.answer(u.path, q, self.headers)
                if owner.mode == "slow":
                    time.sleep(owner.delay_s)
                owner.requests.append(u.path)
                data = body if isinstance(body, bytes) else json.dumps(body).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    for k, v in extra.items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (its timeout)

        self._httpd = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self._httpd.daemon_threads = True
        self.port = self._httpd.server_address[1]
        threading.Thread(target=self._httpd.serve_forever, daemon=True,
                         kwargs={"poll_interval": 0.05}).start()
        return self

    def stop(self):
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def fault(self) -> tuple[int, object, dict] | None:
        """The answer of a mode that does not depend on the endpoint, or None."""
        if self.mode == "malformed":
            return 200, b"<html>502 Bad Gateway</html>", {}
        if self.mode == "rate_limited":
            return 429, {"error": True, "reason": "Too many requests"}, {
                "Retry-After": str(self.retry_after_s)}
        if self.mode == "error":
            return 500, {"error": True, "reason": "internal error"}, {}
        return None

    def answer(self, path, q, headers):  # pragma: no cover — overridden
        raise NotImplementedError


class OpenMeteoServer(_Base):
    """``/v1/forecast`` from ``inputs`` (15-min ``t_amb_c``, ``ghi_w_per_m2``, UTC index)."""

    def __init__(self, inputs: pd.DataFrame, minutely: bool = True):
        super().__init__()
        self.inputs = inputs
        self.minutely = minutely
        times = [t.to_pydatetime() for t in inputs.index]
        self._temp = dict(zip(times, inputs["t_amb_c"].to_numpy(float), strict=True))
        self._g = dict(zip(times, inputs["ghi_w_per_m2"].to_numpy(float), strict=True))

    def _t(self, t: datetime) -> float | None:
        v = self._temp.get(t)
        return None if v is None else float(v)

    def _ghi(self, begin: datetime, end: datetime) -> float | None:
        vals = []
        t = begin
        while t < end:
            if t not in self._g:
                return None
            vals.append(self._g[t])
            t += Q
        return float(np.mean(vals))

    def _radiation(self, var: str, begin: datetime, end: datetime, tilt: float, az: float):
        ghi = self._ghi(begin, end)
        if ghi is None:
            return None
        mid = begin + (end - begin) / 2
        cz = max(cos_zenith(mid), 0.0)
        dhi = 0.5 * ghi
        dni = 0.0 if cz < 0.05 else min((ghi - dhi) / cz, 1000.0)
        if var == "shortwave_radiation":
            return round(ghi, 1)
        if var == "diffuse_radiation":
            return round(dhi, 1)
        if var == "direct_normal_irradiance":
            return round(dni, 1)
        # global_tilted_irradiance: beam on the plane + isotropic diffuse + ground (albedo 0.2);
        # a south-facing plane gets cos(aoi) ≈ cos(zenith − tilt) at noon (azimuth ignored off 0)
        tr = math.radians(tilt)
        zen = math.acos(min(1.0, cz)) if cz > 0 else math.pi / 2
        cos_aoi = max(0.0, math.cos(zen - tr) * math.cos(math.radians(az)))
        gti = dni * cos_aoi + dhi * (1 + math.cos(tr)) / 2 + ghi * 0.2 * (1 - math.cos(tr)) / 2
        return round(gti, 1)

    def answer(self, path, q, headers):
        f = self.fault()
        if f is not None:
            return f
        if path != "/v1/forecast":
            return 404, {"error": True, "reason": "Not Found"}, {}
        if q.get("timezone") != "UTC":
            return 400, {"error": True, "reason": "this fake answers timezone=UTC only"}, {}
        tilt, az = float(q.get("tilt", 0)), float(q.get("azimuth", 0))
        doc = {"latitude": float(q["latitude"]), "longitude": float(q["longitude"]),
               "generationtime_ms": 0.2, "utc_offset_seconds": 0, "timezone": "GMT",
               "timezone_abbreviation": "GMT", "elevation": 200.0}
        t_unit = "°F" if self.mode == "wrong_units" else "°C"
        for block, step, k0, k1 in (("minutely_15", Q, "start_minutely_15", "end_minutely_15"),
                                    ("hourly", H, "start_hour", "end_hour")):
            if block not in q or (block == "minutely_15" and not self.minutely):
                continue
            start = datetime.fromisoformat(q[k0]).replace(tzinfo=UTC)
            end = datetime.fromisoformat(q[k1]).replace(tzinfo=UTC)
            times = []
            t = start
            while t <= end:
                times.append(t)
                t += step
            variables = q[block].split(",")
            data: dict = {"time": [_naive(t) for t in times]}
            units = {"time": "iso8601"}
            cut = times[0] + timedelta(hours=self.partial_h) if times else None
            for var in variables:
                if var == "temperature_2m":
                    vals = [self._t(t) for t in times]
                    if self.mode == "kelvin":
                        vals = [None if v is None else v + 273.15 for v in vals]
                    units[var] = t_unit
                else:
                    vals = [self._radiation(var, t - step, t, tilt, az) for t in times]
                    units[var] = "W/m²"
                if self.mode == "partial":
                    vals = [v if t < cut else None for t, v in zip(times, vals, strict=True)]
                data[var] = vals
            if self.mode == "nan" and variables:
                data[variables[0]][len(times) // 2] = float("nan")
            doc[block], doc[f"{block}_units"] = data, units
        body = json.dumps(doc).encode()  # NaN written as the literal NaN (not JSON)
        return 200, body, {}


class ElectricityMapsServer(_Base):
    """``/v3/carbon-intensity/forecast`` and ``/history`` from ``inputs`` (``ci_g_per_kwh``)."""

    def __init__(self, inputs: pd.DataFrame, token: str, zone: str = "CH",
                 horizon_h: int = 48):
        super().__init__()
        self.inputs, self.token, self.zone, self.horizon_h = inputs, token, zone, horizon_h
        self.now = datetime.now(UTC)  # the service's clock: tests set it to the cycle's time
        self._c = dict(zip((t.to_pydatetime() for t in inputs.index),
                           inputs["ci_g_per_kwh"].to_numpy(float), strict=True))

    def _ci(self, hour: datetime) -> float | None:
        vals = [self._c.get(hour + k * Q) for k in range(4)]
        return None if None in vals else round(float(np.mean(vals)), 2)

    def answer(self, path, q, headers):
        if headers.get("auth-token") != self.token or self.mode == "expired":
            return 401, {"message": "Invalid or expired auth-token"}, {}
        f = self.fault()
        if f is not None:
            return f
        if q.get("zone") != self.zone:
            return 400, {"message": f"zone {q.get('zone')} not in this plan"}, {}
        eft = q.get("emissionFactorType", "lifecycle")
        hour0 = self.now.replace(minute=0, second=0, microsecond=0)
        if path == "/v3/carbon-intensity/forecast":
            n = int(self.partial_h) if self.mode == "partial" else self.horizon_h
            rows = [{"carbonIntensity": self._ci(hour0 + k * H), "datetime": _zulu(hour0 + k * H)}
                    for k in range(n)]
            rows = [r for r in rows if r["carbonIntensity"] is not None]
            if self.mode == "wrong_units":
                for r in rows:
                    r["unit"] = "lbCO2eq/MWh"
            if self.mode == "nan" and rows:
                rows[len(rows) // 2]["carbonIntensity"] = float("nan")
            doc = {"zone": self.zone, "forecast": rows, "updatedAt": _zulu(self.now)}
            return 200, json.dumps(doc).encode(), {}
        if path == "/v3/carbon-intensity/history":
            rows = []
            for k in range(24, 0, -1):
                t = hour0 - k * H
                rows.append({"zone": self.zone, "carbonIntensity": self._ci(t),
                             "datetime": _zulu(t), "updatedAt": _zulu(t + H),
                             "createdAt": _zulu(t + H), "emissionFactorType": eft,
                             "isEstimated": False, "estimationMethod": None})
            return 200, {"zone": self.zone, "history": rows}, {}
        return 404, {"message": "Not found"}, {}
