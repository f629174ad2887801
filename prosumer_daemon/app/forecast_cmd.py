"""The ``forecast`` and ``forecast-skill`` commands (issue 14).

``fetch_once(config)`` asks every configured forecast source once (``forecasts:`` of the daemon
YAML: Open-Meteo, Electricity Maps and its history, the table) and returns one row per source:
issue time, horizon, the first values, the state (``ok`` or the error); ``report`` prints them
as short tables, ``to_json`` / ``write_png`` write them out. Nothing is archived or written
elsewhere: a diagnostic.

``skill(config, since, until)`` scores the archived forecasts (``forecasts.archive``) per source,
quantity and lead hour (MAE, RMSE, bias) against what was measured: the historian's ``t_amb_c``
and ``ghi_w_per_m2`` (15-min means), and the carbon intensity the carbon source recorded as
history (Electricity Maps ``/history``, archived as ``observed``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

from prosumer_daemon.app.wiring import forecast_archive, forecast_sources
from prosumer_daemon.domain.timegrid import iso_utc
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.runtime.daemon_config import load_daemon_config
from prosumer_daemon.runtime.forecast_sources import forecast_skill
from prosumer_daemon.runtime.scheduler import current_slot


@dataclass
class SourceResult:
    """One source's answer (or failure) to one fetch."""

    input: str
    service: str
    kind: str  # forecast / observed
    state: str = "ok"
    series: object = None  # ForecastSeries
    seconds: float = 0.0
    first: dict[str, list[float]] = field(default_factory=dict)

    def to_json(self) -> dict:
        s = self.series
        doc = {"input": self.input, "service": self.service, "kind": self.kind,
               "state": self.state, "seconds": round(self.seconds, 3)}
        if s is not None:
            doc.update(issued_utc=iso_utc(s.issued_utc), units=dict(s.units),
                       start_utc=iso_utc(s.valid_utc[0]) if s.valid_utc else None,
                       horizon_h=len(s.valid_utc) / 4,
                       valid_utc=[iso_utc(t) for t in s.valid_utc],
                       values={q: list(v) for q, v in s.values.items()})
        return doc


def fetch_once(config: str | Path, now_utc: datetime | None = None,
               horizon_h: float | None = None) -> list[SourceResult]:
    """Every configured source asked once (module docstring)."""
    cfg = load_daemon_config(config)
    t0 = current_slot(now_utc or datetime.now(UTC))
    horizon = horizon_h or cfg.forecasts.fetch_horizon_h
    out = []
    for name, (src, policy) in forecast_sources(cfg).items():
        calls = [("forecast", lambda s=src, p=policy: s.fetch(t0, horizon, t0,
                                                               p.fetch_deadline_s))]
        if policy.history_every is not None and hasattr(src, "history"):
            calls.append(("observed", lambda s=src, p=policy: s.history(t0, p.fetch_deadline_s)))
        for kind, call in calls:
            r = SourceResult(name, src.name, kind)
            t = time.perf_counter()
            try:
                r.series = call()
                r.first = {q: list(v[:4]) for q, v in r.series.values.items()}
            except Exception as err:  # noqa: BLE001 — reported per source
                r.state = f"{getattr(err, 'kind', type(err).__name__)}: {err}"
            r.seconds = time.perf_counter() - t
            out.append(r)
        closer = getattr(src, "close", None)
        if closer is not None:
            closer()
    return out


def report(results: list[SourceResult]) -> str:
    """A short table per source: issue time, horizon, the first values, the state."""
    lines = []
    for r in results:
        s = r.series
        lines.append(f"{r.input}: {r.service} ({r.kind}) — {r.state} [{r.seconds:.2f} s]")
        if s is None:
            continue
        span = (f"{iso_utc(s.valid_utc[0])} … {iso_utc(s.end_utc)}"
                if s.valid_utc else "no values")
        lines.append(f"  issued {iso_utc(s.issued_utc)}, {len(s.valid_utc) / 4:g} h: {span}")
        width = max(len(q) for q in s.values) if s.values else 0
        times = [f"{t:%H:%M}" for t in s.valid_utc[:4]]
        lines.append(f"  {'':{width}}  " + "  ".join(f"{t:>8}" for t in times))
        for q, vals in s.values.items():
            lines.append(f"  {q:{width}}  " + "  ".join(f"{v:8.2f}" for v in vals[:4]))
    return "\n".join(lines)


def to_json(results: list[SourceResult], path: Path) -> None:
    path.write_text(json.dumps({"sources": [r.to_json() for r in results]}, indent=1) + "\n")


def write_png(results: list[SourceResult], path: Path) -> None:
    """One panel per quantity kind (temperature, irradiance, carbon) with every series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {"t_amb_c": "°C", "_w_per_m2": "W/m²", "ci_g_per_kwh": "gCO₂eq/kWh"}
    fig, axes = plt.subplots(len(groups), 1, figsize=(9, 7), sharex=True)
    for ax, (key, unit) in zip(axes, groups.items(), strict=True):
        for r in results:
            if r.series is None:
                continue
            for q, vals in r.series.values.items():
                if key in q:
                    ax.step(r.series.valid_utc, vals, where="post",
                            label=f"{r.service} {q}" + (" (history)" if r.kind == "observed"
                                                        else ""))
        ax.set_ylabel(unit)
        if ax.has_data():
            ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("UTC")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def skill(config: str | Path, since: datetime, until: datetime | None = None,
          lead_step_h: float = 1.0) -> list[dict]:
    """The archived forecasts scored per lead time (module docstring)."""
    from adapters.forecast.series import floor_quarter
    from adapters.historian_sql import SqlHistorian, engine_for, load_mapping

    cfg = load_daemon_config(config)
    archive = forecast_archive(cfg)
    if archive is None:
        raise ConfigError(f"{cfg.source}: forecasts.archive is not set: no forecasts are kept "
                          "to score")
    until = until or datetime.now(UTC)
    rows = archive.rows(since, until)
    measured: dict[str, dict[datetime, float]] = {}
    quantities = {q for _, q, *_ in rows}
    mapping = load_mapping(cfg.historian)
    historian = SqlHistorian(engine_for(mapping.connection), mapping)
    for q in sorted(quantities & {"t_amb_c", "ghi_w_per_m2"}):
        acc: dict[datetime, list[float]] = {}
        for t, v in historian.history(q, since, until):
            acc.setdefault(floor_quarter(t), []).append(float(v))
        measured[q] = {t: sum(v) / len(v) for t, v in acc.items()}
    obs = archive.rows(since - timedelta(days=1), until, kind="observed")
    for _, q, _issued, valid, v in obs:
        measured.setdefault(q, {})[valid] = v  # the newest record of each interval wins
    return forecast_skill(rows, measured, lead_step_h=lead_step_h)


def skill_table(rows: list[dict]) -> str:
    if not rows:
        return "no archived forecast with a measured value in the window"
    head = f"{'source':<18} {'quantity':<22} {'lead h':>6} {'n':>6} {'MAE':>9} {'RMSE':>9} " \
           f"{'bias':>9}"
    lines = [head]
    for r in rows:
        lines.append(f"{r['source']:<18} {r['quantity']:<22} {r['lead_h']:>6g} {r['n']:>6} "
                     f"{r['mae']:>9.3f} {r['rmse']:>9.3f} {r['bias']:>+9.3f}")
    return "\n".join(lines)
