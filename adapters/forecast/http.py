"""A small JSON-over-HTTP client for the forecast services: timeouts, bounded retries with
exponential backoff, ``Retry-After`` on 429/503, one total budget per call.

``JsonHttp.get_json(path, params, headers=…, deadline_s=…)`` returns the decoded JSON object or
raises ``ForecastFetchError`` with a ``kind``:

* ``unreachable`` (connection refused, DNS, reset) and ``timeout`` — retried;
* ``http`` — 5xx and 408 are retried, any other status is not;
* ``unauthorized`` — 401/403, never retried (an expired or wrong token does not heal);
* ``rate_limited`` — 429: retried after ``Retry-After`` only when that fits the budget, else
  raised with ``retry_after_s`` so the caller does not ask again before then;
* ``malformed`` — a 200 whose body is not a JSON object.

Every attempt gets at most what is left of ``deadline_s``; the backoff sleeps count too, so a
call never takes longer than its budget (plus one socket operation's granularity — the caller
waits on a thread with a hard limit as well). Error texts carry the service name, the status and
the service's short reason, never request headers (tokens travel in headers only). httpx's own
request lines (INFO) are held at WARNING here: one line per request every cycle is noise in the
journal. Touches: the network.
"""

from __future__ import annotations

import email.utils
import logging
import time
from collections.abc import Mapping
from datetime import UTC, datetime

import httpx

from prosumer_daemon.ports import ForecastFetchError

_httpx_log = logging.getLogger("httpx")
if _httpx_log.level == logging.NOTSET:
    _httpx_log.setLevel(logging.WARNING)

USER_AGENT = "prosumer-daemon/0.1"


def retry_after_s(value: str | None, now: datetime | None = None) -> float | None:
    """``Retry-After`` as seconds: delta-seconds or an HTTP date; None when absent or bad."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - (now or datetime.now(UTC))).total_seconds())


def _reason(resp: httpx.Response) -> str:
    """The service's short reason from an error body (Open-Meteo ``reason``, Electricity Maps
    ``message``/``error``), at most 200 characters."""
    try:
        doc = resp.json()
    except ValueError:
        text = resp.text.strip()
        return " ".join(text.split())[:200]
    if isinstance(doc, dict):
        for key in ("reason", "message", "error"):
            if isinstance(doc.get(key), str):
                return " ".join(doc[key].split())[:200]
    return ""


class JsonHttp:
    """One service's HTTP client (see the module docstring). ``transport``: tests only."""

    def __init__(self, base_url: str, what: str, *, timeout_s: float = 5.0, retries: int = 2,
                 backoff_s: float = 0.5, transport: httpx.BaseTransport | None = None):
        if not base_url.startswith(("http://", "https://")):
            raise ValueError(f"{what}: base_url {base_url!r} must start with http:// or https://")
        self.what = what
        self.timeout_s, self.retries, self.backoff_s = float(timeout_s), int(retries), backoff_s
        self._client = httpx.Client(
            base_url=base_url.rstrip("/"), timeout=timeout_s, follow_redirects=False,
            headers={"User-Agent": USER_AGENT, "Accept": "application/json"}, transport=transport)
        self.calls = 0  # HTTP requests sent (for tests and the forecast command)

    def close(self) -> None:
        self._client.close()

    def get_json(self, path: str, params: Mapping[str, str | int | float], *,
                 headers: Mapping[str, str] | None = None, deadline_s: float) -> dict:
        t_end = time.monotonic() + max(0.0, deadline_s)
        attempt = 0
        while True:
            remaining = t_end - time.monotonic()
            if remaining <= 0.0:
                raise ForecastFetchError(f"{self.what}: no answer within the {deadline_s:g}-s "
                                         "budget", "timeout")
            err, wait = self._attempt(path, params, headers, min(self.timeout_s, remaining))
            if isinstance(err, dict):
                return err
            attempt += 1
            remaining = t_end - time.monotonic()
            if wait is None:
                wait = self.backoff_s * 2 ** (attempt - 1)
            if attempt > self.retries or err.kind not in ("unreachable", "timeout", "http",
                                                          "rate_limited") or wait > remaining:
                if err.kind == "rate_limited" and err.retry_after_s is None:
                    err.retry_after_s = wait
                raise err
            time.sleep(wait)

    def _attempt(self, path, params, headers, timeout_s: float):
        """One request: (decoded JSON object, None) or (ForecastFetchError, wait or None)."""
        self.calls += 1
        try:
            resp = self._client.get(path, params=dict(params), headers=dict(headers or {}),
                                    timeout=httpx.Timeout(timeout_s))
        except httpx.TimeoutException as err:
            return ForecastFetchError(f"{self.what}: no answer within {timeout_s:.3g} s "
                                      f"({type(err).__name__})", "timeout"), None
        except httpx.HTTPError as err:  # connect refused, reset, DNS, protocol errors
            return ForecastFetchError(f"{self.what}: unreachable ({type(err).__name__}: "
                                      f"{err})", "unreachable"), None
        code = resp.status_code
        if code == 200:
            try:
                doc = resp.json()
            except ValueError as err:
                return ForecastFetchError(f"{self.what}: the answer is not JSON ({err})",
                                          "malformed"), float("inf")
            if not isinstance(doc, dict):
                return ForecastFetchError(f"{self.what}: the answer is a JSON "
                                          f"{type(doc).__name__}, expected an object",
                                          "malformed"), float("inf")
            return doc, None
        if code in (401, 403):
            return ForecastFetchError(f"{self.what}: HTTP {code}, the token was refused "
                                      "(expired, revoked or wrong)", "unauthorized"), None
        reason = _reason(resp)
        suffix = f": {reason}" if reason else ""
        if code == 429:
            after = retry_after_s(resp.headers.get("Retry-After"))
            return ForecastFetchError(f"{self.what}: HTTP 429, rate limited"
                                      + (f" (Retry-After {after:g} s)" if after is not None
                                         else "") + suffix, "rate_limited", after), after
        if code >= 500 or code == 408:
            after = retry_after_s(resp.headers.get("Retry-After")) if code == 503 else None
            return ForecastFetchError(f"{self.what}: HTTP {code}{suffix}", "http", after), after
        return ForecastFetchError(f"{self.what}: HTTP {code}{suffix}", "http"), float("inf")
