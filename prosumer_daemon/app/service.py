"""The running daemon: ``once`` (one cycle) and ``serve`` (the service: scheduler, hot reload,
HTTP API, systemd notify)."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from prosumer_daemon.app.wiring import (
    build_daemon,
    close_channels,
)
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.runtime.envelope_stage import FlexStage
from prosumer_daemon.runtime.guard import guard_for
from prosumer_daemon.runtime.memory import cap_arenas, trim_heap


def once(config: str | Path, *, dry_run: bool = False, at: datetime | None = None):
    """One cycle now (or planned for ``at``: a replay of the historian's data; heartbeat and
    lease still come from the real clock). A dry run first checks every device read-only
    (``preflight.check_devices``) and returns ``(result, device rows)``; otherwise
    ``(result, [])``."""
    import asyncio
    from datetime import UTC

    from prosumer_daemon.preflight import check_devices, require_historian_url
    from prosumer_daemon.runtime.scheduler import current_slot

    require_historian_url(config)  # production: never on an implicit, empty SQLite file
    t0 = current_slot(at or datetime.now(UTC))
    cycle, _, _ = build_daemon(
        config, dry_run=dry_run,
        suffix="" if dry_run else f"-once{int(datetime.now(UTC).timestamp())}")

    async def go():
        rows = await check_devices(r.device.map for r in cycle.routes) if dry_run else []
        try:
            return await cycle.run(t0), rows
        finally:
            await cycle.close()
            await asyncio.to_thread(close_channels, cycle)  # the VEN sends its reports

    return asyncio.run(go())

def site_config_status(reloader) -> dict:
    """The site file in ``status.json``: the version in force, its warnings and the edit
    rejected last (``null`` once a good version is in force again)."""
    rej = reloader.rejected
    return {"path": str(reloader.path), "version": reloader.version,
            "warnings": list(reloader.warnings), "rejected": None if rej is None else rej.to_json()}


def serve(config: str | Path, *, cycles: int | None = None, period_s: float | None = None,
          environ=None) -> int:
    """The service: APScheduler cron at :00/:15/:30/:45 UTC, sd_notify READY/WATCHDOG/STATUS,
    the status file, site-config hot reload keeping the last good version.

    Tests: ``period_s`` fires the scheduler every ``period_s`` seconds instead of every 15 min;
    the cycles then plan for consecutive quarter hours from the current one (the k-th cycle at
    ``current_slot(first fire) + k · 15 min``), because a cycle works on the 15-min grid and its
    cycle id has minute resolution. ``environ`` replaces ``os.environ`` for sd_notify.
    """
    import asyncio
    from datetime import timedelta

    from prosumer_daemon.app.status_page import status_page_for
    from prosumer_daemon.domain.timegrid import QUARTER_HOUR
    from prosumer_daemon.forecasting.builder import ForecastBuilder, ForecastSettings
    from prosumer_daemon.preflight import require_historian_url
    from prosumer_daemon.runtime.forecast_sources import plan_level
    from prosumer_daemon.runtime.health import Notifier, status_document, write_status
    from prosumer_daemon.runtime.logging import configure
    from prosumer_daemon.runtime.reload import ConfigReloader
    from prosumer_daemon.runtime.scheduler import CycleScheduler, current_slot

    configure(json=True)
    cap_arenas()
    require_historian_url(config)  # production: never on an implicit, empty SQLite file
    cycle, cfg, http = build_daemon(config)
    reloader = ConfigReloader(cfg.site)
    page = status_page_for(cfg, cycle, http, site_config_version=reloader.version)
    notifier = Notifier(environ)
    if period_s is None:
        sched = CycleScheduler(grace_s=cfg.grace_s)
    else:
        sched = CycleScheduler(timedelta(seconds=period_s), grace_s=cfg.grace_s)
    planned: list[datetime] = []
    http_port = [0]  # the DSO API's bound port, for status.json (port 0 in tests: any free one)

    def apply_site(site: SiteParams, structural: bool) -> None:
        """Every holder of the site model takes the new one: the cycle, the MPC (problem
        rebuilt), the rule-based fallback, the guard's device limits, the forecast builder and
        the envelope stage (its FlexService keeps the flex settings it started with)."""
        cycle.site = site
        cycle.controller.rebuild(site)
        cycle.rules.site = site
        if structural:
            cycle.rules.reset()
        cycle.guard = guard_for(site, [route.device.map for route in cycle.routes])
        fb = cycle.forecast_source.builder  # horizon length, PV and EV target come from the site
        cycle.forecast_source.builder = ForecastBuilder(
            site, ForecastSettings().for_table(), 0, fb.inputs, fb.sessions)
        if isinstance(cycle.envelope_stage, FlexStage):
            cycle.envelope_stage.agent.use_site(site)

    async def one(t0):
        if period_s is not None:  # accelerated: consecutive quarter hours from the first fire
            t0 = planned[-1] + QUARTER_HOUR if planned else current_slot(t0)
            planned.append(t0)
        r = reloader.poll()
        if r.reloaded:
            apply_site(reloader.current(), r.structural)
        res = await cycle.run(t0)
        trim_heap()
        rejected = reloader.summary()  # a rejected site-config edit: in systemctl status too
        fc = getattr(cycle.forecast_source, "inputs", None)  # weather/carbon sources (issue 14)
        degraded_inputs = fc.degraded_inputs(t0) if fc is not None else {}
        notifier.status(f"cycle {res.cycle_id}: {plan_level(res.level, degraded_inputs)}"
                        + (f"; {rejected}" if rejected else ""))
        status = status_document(last_cycle_utc=t0, fallback_level=res.level,
                             sources={"historian": not any(
                                 "unavailable" in v for v in res.degraded.values()),
                                 **{f"device:{d}": d not in res.device_errors
                                    for d in (r.device.name for r in cycle.routes)},
                                 "audit": bool(res.audit_ok)},
                             extra={"cycle_id": res.cycle_id, "degraded": sorted(res.degraded),
                                    "site_config": site_config_status(reloader),
                                    **({} if fc is None else {
                                        "forecast_sources": fc.status(),
                                        "degraded_inputs": degraded_inputs,
                                        "plan_level": plan_level(res.level, degraded_inputs)}),
                                    **({"dso_http_port": http_port[0]} if http_port[0] else {})})
        await page.after_cycle(res, status)  # the status page shows what status.json says
        if cfg.status_file is not None:
            try:
                write_status(cfg.status_file, doc=status)
            except OSError as err:  # the status file is for the operator; never stop for it
                cycle.log.warning("status_file_failed", error=str(err))

    async def main() -> int:
        import signal
        import threading

        interval = notifier.watchdog_interval_s()

        async def pet():
            while True:
                notifier.watchdog()
                await asyncio.sleep(interval)

        server = None
        if http is not None:  # the DSO HTTP API on this event loop, next to the cycle
            from adapters.dso.http_api import serve_in_loop

            server, task, port = await serve_in_loop(http[0], cfg.dso_http.listen,
                                                     cfg.dso_http.port)
            cycle.log.info("dso_http_listening", listen=cfg.dso_http.listen, port=port)
            if cfg.status_file is not None:
                http_port[0] = port
        await page.start()  # the status page's own server (only without the DSO API)
        if threading.current_thread() is threading.main_thread():
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGINT):  # graceful: finish, then stop
                loop.add_signal_handler(sig, sched.stop)
        dog = asyncio.create_task(pet()) if interval else None
        notifier.ready()
        try:
            return await sched.serve(one, cycles)
        finally:
            notifier.stopping()
            if dog is not None:
                dog.cancel()
            if server is not None:
                server.should_exit = True
                await task
            await page.stop()
            await cycle.close()
            await asyncio.to_thread(close_channels, cycle)  # the VEN sends its reports

    return asyncio.run(main())


# --- the soak (issue 6): fault hooks for run_demo, run_chaos ---------------------------------
