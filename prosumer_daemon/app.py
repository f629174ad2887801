"""Composition root: the only module of ``prosumer_daemon`` that may import ``adapters``.

It wires configuration, data sources and controllers together for the CLI commands.
"""

from __future__ import annotations

import contextlib
import gc
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from prosumer_daemon.config import load_site_config
from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.errors import InputError
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts


def load_site(path: str | Path) -> SiteParams:
    return load_site_config(path)


def build_controller(site: SiteParams, name: str = "mpc", mode: str | None = None):
    if name == "mpc":
        return MpcController(site, mode=mode)
    if name == "baseline":
        return RuleBasedController(site)
    raise ValueError(f"unknown controller {name!r} (mpc, baseline)")


def plan_from_scenario(config: str | Path, t0_utc: datetime, *, mode: str | None = None,
                       t_room_c: float | None = None, t_dhw_c: float = 50.0,
                       soc_bat_pct: float = 50.0, soc_ev_pct: float = 50.0) -> Plan:
    """One MPC step at ``t0_utc`` on the shipped scenario with perfect forecasts."""
    site = load_site(config)
    fc = reference_forecasts(site, t0_utc)
    st = default_state(site, fc, t_room_c=t_room_c, t_dhw_c=t_dhw_c, soc_bat_pct=soc_bat_pct,
                       soc_ev_pct=soc_ev_pct)
    return build_controller(site, "mpc", mode).make_step(st, fc)


def plan_summary(plan: Plan) -> str:
    """A short human summary of a plan."""
    r, sp = plan.report, plan.setpoints
    dt = plan.dt_h
    imp = float(np.sum(plan.p_gtb_kw * dt))
    exp = float(np.sum(-plan.p_btg_kw * dt)) + 0.0
    pen = sum(r.penalties_g.values()) + r.ev_departure_penalty_g
    gap = "" if r.mip_gap is None else f", gap {r.mip_gap:.2%}"
    lines = [
        f"plan from {plan.t0_utc.isoformat()} over {float(dt.sum()):g} h in {plan.n} steps: "
        f"{r.status} ({r.solver}, {r.wall_s:.3f} s wall, {r.solver_s:.3f} s solver{gap})",
        f"  emissions {r.emissions_kg:.3f} kg CO2-eq; import {imp:.2f} kWh, export {exp:.2f} kWh;"
        f" penalties {pen:.1f} g",
        "  first step: SH " + ", ".join(f"{k} {v:.2f} kW" for k, v in sp.phi_sh_kw.items())
        + f" (thermal; {sp.p_sh_kw:.2f} kW el.), DHW {'on' if sp.dhw_on else 'off'}, "
        f"battery {sp.p_bat_kw:+.2f} kW, EV {sp.p_ev_kw:+.2f} kW"
        + ("" if sp.p_pv_limit_kw is None else f", PV limit {sp.p_pv_limit_kw:.2f} kW"),
        f"  end of horizon: tank {plan.t_dhw_c[-1]:.1f} °C, battery {plan.soc_bat_pct[-1]:.1f} %,"
        f" EV {plan.soc_ev_pct[-1]:.1f} %",
    ]
    return "\n".join(lines)


def identify_from_csv(history_csv: str | Path, mapping_yaml: str | Path) -> dict:
    """Fit room/tank models from a history table with a user mapping; returns the YAML document
    (site-config ``model`` blocks plus each fit's k-step RMSE)."""
    import pandas as pd
    import yaml

    from prosumer_daemon.errors import ConfigError, DataError
    from prosumer_daemon.identification.mapping import parse_mapping, roles
    from prosumer_daemon.identification.thermal import identify_room, identify_tank

    try:
        raw = yaml.safe_load(Path(mapping_yaml).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{mapping_yaml}: {err}") from err
    m = parse_mapping(raw, str(mapping_yaml))
    try:
        df = pd.read_csv(history_csv, sep=m.separator, comment="#")
    except (OSError, ValueError) as err:
        raise DataError(f"{history_csv}: cannot read: {err}") from err
    if m.time_column not in df.columns:
        raise DataError(f"{history_csv}: no time column {m.time_column!r} "
                        f"(columns: {', '.join(map(str, df.columns))})")
    try:
        df.index = pd.DatetimeIndex(pd.to_datetime(df.pop(m.time_column), utc=True))
    except (ValueError, TypeError) as err:
        raise DataError(f"{history_csv}: column {m.time_column!r} is not a time: {err}") from err
    for col, factor in m.scale.items():
        if col not in df.columns:
            raise DataError(f"{history_csv}: scale names unknown column {col!r}")
        df[col] = df[col] * factor
    fit_kw = {"k_steps": m.k_steps, "delta": m.huber_delta}

    def fit_doc(fit) -> dict:
        return {"k_steps": fit.k_steps, "rmse_k_step_k": round(fit.rmse_k_step, 4),
                "rmse_mean_1_to_k_k": round(fit.rmse_mean_1_to_k, 4),
                "rmse_1_step_k": round(fit.rmse_1_step, 4), "windows": fit.n_windows,
                "success": bool(fit.success)}

    out: dict = {"source": str(history_csv), "rooms": []}
    try:
        for name, cols in m.rooms.items():
            coeffs, fit = identify_room(df, roles(cols), name, step_min=m.step_min, **fit_kw)
            model = {k: float(v) for k, v in coeffs.items() if k != "name"}
            out["rooms"].append({"name": name, "model": model, "fit": fit_doc(fit)})
        if m.tank is not None:
            coeffs, fit = identify_tank(df, roles(m.tank), step_min=m.step_min, **fit_kw)
            out["tank"] = {"model": {k: float(v) for k, v in coeffs.items()},
                           "fit": fit_doc(fit)}
    except (KeyError, ValueError) as err:
        raise DataError(f"{history_csv}: {err}") from err
    return out


def simulate(scenario: str, controllers: tuple[str, ...], out_dir: str | Path, *,
             start=None, days: int | None = None, seed: int | None = None,
             flex_requests: tuple = (), dso_random: int = 0, dso_boundary: bool = False,
             grid_target: bool | None = None, progress=None) -> dict:
    """Run the virtual experiment and write kpis.json, timeseries.csv and figures.

    One controller: files in ``out_dir``; several (``--compare``): ``out_dir/<controller>/`` plus
    ``comparison.json``. Returns the comparison document.
    """
    import json
    from dataclasses import replace

    from prosumer_daemon.simulation.experiment import run_experiment
    from prosumer_daemon.simulation.kpis import reduction_pct
    from prosumer_daemon.simulation.scenario_config import load_scenario
    from prosumer_daemon.simulation.twin import load_twin_config

    scn = load_scenario(scenario, start=start, days=days, seed=seed)
    site = load_site(scn.site_path)
    if grid_target is not None:  # the inverter's grid-target mode on/off for this run
        site = replace(site, flex=replace(site.flex, grid_target_mode=grid_target))
    twin_params = load_twin_config(scn.twin_path)
    from prosumer_daemon.simulation.flex_experiment import RandomDso

    rnd = RandomDso(dso_random, seed=scn.seed, boundary=dso_boundary) if dso_random else None
    exp = run_experiment(scn, site, twin_params, controllers, flex_requests=flex_requests,
                         random_dso=rnd, progress=progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rooms = list(site.room_names)
    doc: dict = {
        "scenario": {"name": scn.name, "start_utc": scn.start_utc.isoformat(),
                     "end_utc": scn.end_utc.isoformat(), "days": scn.days, "seed": scn.seed},
        "identification": exp.identification,
        "history_wall_s": exp.history_wall_s,
        "controllers": {},
    }
    base = exp.runs.get("baseline")
    perf = exp.runs.get("perfect")
    for name, run in exp.runs.items():
        folder = out if len(exp.runs) == 1 else out / name
        folder.mkdir(parents=True, exist_ok=True)
        k = dict(run.kpis)
        k["wall_s"] = run.wall_s
        k["ev_departure_details"] = [d.__dict__ for d in run.departures]
        (folder / "kpis.json").write_text(json.dumps(k, indent=1) + "\n")
        run.timeseries.to_csv(folder / "timeseries.csv", index=False)
        _figures(run.timeseries, rooms, folder, f"{scn.name}: {name}")
        entry = {"kpis": k}
        if base is not None:
            entry["reduction_vs_baseline_pct"] = reduction_pct(k["emission_kg"],
                                                               base.kpis["emission_kg"])
            bf, cf = base.kpis["avg_footprint_g_per_kwh"], k["avg_footprint_g_per_kwh"]
            entry["footprint_reduction_vs_baseline_pct"] = (
                reduction_pct(cf, bf) if bf and cf else None)
        if perf is not None:
            entry["gap_to_perfect_pct"] = -reduction_pct(k["emission_kg"],
                                                         perf.kpis["emission_kg"])
        doc["controllers"][name] = entry
    (out / "identification.json").write_text(json.dumps(exp.identification, indent=1) + "\n")
    if len(exp.runs) > 1:
        (out / "comparison.json").write_text(json.dumps(doc, indent=1) + "\n")
        try:
            from prosumer_daemon.simulation.plots import write_comparison_figure

            write_comparison_figure({n: r.timeseries for n, r in exp.runs.items()},
                                    out / "comparison.png")
        except ImportError:
            pass
    return doc


def _figures(df, rooms, folder: Path, title: str) -> None:
    try:
        from prosumer_daemon.simulation.plots import write_figures
    except ImportError:  # plots need matplotlib
        return
    write_figures(df, rooms, folder, title)


def comparison_table(doc: dict) -> str:
    """The printed table of ``simulate --compare`` (and of a single run)."""
    rows = [f"{'controller':<10} {'emission kg':>11} {'footprint g/kWh':>15} {'import kWh':>10} "
            f"{'export kWh':>10} {'comfort K·h':>12} {'DHW K·h':>8} {'EV short kWh':>12} "
            f"{'vs baseline':>11} {'vs perfect':>10}"]
    for name, e in doc["controllers"].items():
        k = e["kpis"]
        fp = k["avg_footprint_g_per_kwh"]
        red = e.get("reduction_vs_baseline_pct")
        gap = e.get("gap_to_perfect_pct")
        rows.append(
            f"{name:<10} {k['emission_kg']:>11.2f} {fp if fp is None else round(fp, 1):>15} "
            f"{k['import_kwh']:>10.1f} {k['export_kwh']:>10.1f} "
            f"{sum(k['comfort_kh'].values()):>12.2f} {k['dhw_violation_kh']:>8.2f} "
            f"{k['ev_departure_shortfall_kwh']:>12.2f} "
            f"{'' if red is None else f'{red:+.1f} %':>11} "
            f"{'' if gap is None else f'{gap:+.1f} %':>10}")
    for name, e in doc["controllers"].items():
        f = e["kpis"].get("flex_summary")
        if f:
            rows.append(flex_line(name, f, e["kpis"].get("flex_emission_cost_kg")))
    return "\n".join(rows)


def flex_line(name: str, f: dict, cost_kg: float | None) -> str:
    """One controller's DSO figures: answers, delivery, over-/under-promise, costs."""
    def rate(v):
        return "n/a" if v is None else f"{100 * v:.0f} %"
    return (f"{name}: DSO requests {f['requests']}, accepted {f['accepted']}, delivered ok "
            f"{f['delivered_ok']}/{f['finished']}; over-promise {f['over_promised']} "
            f"({rate(f.get('over_promise_rate'))}: under-delivered {f['under_delivered']}, "
            f"at a comfort cost {f['delivered_at_comfort_cost']}); under-promise "
            f"{f['under_promised']}/{f['rejected_by_envelope']} rejected by the envelope "
            f"({rate(f.get('under_promise_rate'))}); comfort cost {f['comfort_cost_kh']:.2f} K·h"
            + ("" if cost_kg is None else f"; emission cost of the flexibility "
               f"{cost_kg:+.2f} kg"))


def envelope_from_scenario(config: str | Path, t0_utc: datetime, *, site_id: str = "site",
                           t_room_c: float | None = None, t_dhw_c: float = 50.0,
                           soc_bat_pct: float = 50.0, soc_ev_pct: float = 50.0):
    """One cycle's envelope on the shipped scenario (perfect forecasts): the MPC plan, both
    energy-bound solves and the 15-min bands. Returns the ``Envelope``."""
    from prosumer_daemon.flex.envelope import build_envelope
    from prosumer_daemon.optimization.envelope import EnvelopeProblems

    site = load_site(config)
    fc = reference_forecasts(site, t0_utc)
    st = default_state(site, fc, t_room_c=t_room_c, t_dhw_c=t_dhw_c, soc_bat_pct=soc_bat_pct,
                       soc_ev_pct=soc_ev_pct)
    ctl = MpcController(site)
    plan = ctl.make_step(st, fc)
    bounds = EnvelopeProblems(site, ctl.grid).bounds(ctl.last_inputs, plan)
    return build_envelope(site, site_id, plan, bounds, fc, sequence=1), site


def dso_emulator(folder: str | Path, *, cycles: int, interval_s: float, seed: int,
                 inside_share: float = 0.75, script: str | Path | None = None) -> dict:
    """The emulated DSO on a file channel folder: one random request per new envelope, then a
    check of every answer against what the envelope predicted."""
    import json
    import time
    from datetime import UTC
    from datetime import datetime as dt

    from adapters.dso.emulator import FileDso
    from prosumer_daemon.errors import ConfigError

    items = None
    if script is not None:
        try:
            items = json.loads(Path(script).read_text())
            assert isinstance(items, list)
        except (OSError, ValueError, AssertionError) as err:
            raise ConfigError(f"{script}: a JSON list of requests is needed ({err})") from err
    dso = FileDso(folder, seed=seed, inside_share=inside_share, script=items)
    for i in range(cycles):
        dso.step(dt.now(UTC))
        if i + 1 < cycles:
            time.sleep(interval_s)
    dso.step(dt.now(UTC))
    return dso.ledger.check()


# --- the daemon: cycle wiring, demo, once, run (issue 5) --------------------------------------

REPO = Path(__file__).resolve().parents[1]


def _repo_file(rel: str) -> Path:
    """A shipped config file: relative to the working directory, else to the source tree."""
    p = Path(rel)
    return p if p.exists() else REPO / rel


def guard_for(site: SiteParams, point_maps) -> object:
    """The Guard with the site's device limits intersected with the point maps' min/max."""
    from prosumer_daemon.runtime.guard import Guard, limits_from_site

    pv_max = max((pm.points["p_pv_limit_kw"].max or 0.0 for pm in point_maps
                  if "p_pv_limit_kw" in pm.points), default=None)
    limits = limits_from_site(site, pv_max if pv_max is not None else 0.0)
    if pv_max is None:
        limits.pop("p_pv_limit_kw")
    if any("p_flex_target_kw" in pm.points for pm in point_maps):  # grid-target mode
        b, ev = site.battery, site.ev
        limits["p_flex_target_kw"] = (
            -(b.p_ds_max_kw + ev.p_ds_max_kw + (pv_max or 0.0)),
            site.space_heating.p_max_kw + site.dhw.p_max_kw + b.p_ch_max_kw + ev.p_ch_max_kw)
    for pm in point_maps:
        for name, p in pm.points.items():
            if name in limits:
                lo, hi = limits[name]
                lo = lo if p.min is None else max(lo, p.min)
                hi = hi if p.max is None else min(hi, p.max)
                limits[name] = (lo, max(lo, hi))
    return Guard(limits)


def _libc():
    """glibc through ctypes, or None (another C library, or none found)."""
    global _LIBC
    if _LIBC is None:
        import ctypes
        import ctypes.util

        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _LIBC = lib if hasattr(lib, "malloc_trim") and hasattr(lib, "mallopt") else False
        except OSError:
            _LIBC = False
    return _LIBC or None


_LIBC = None
M_ARENA_MAX = -8  # glibc's mallopt parameter


def trim_heap() -> None:
    """Give freed heap memory back to the OS after a cycle (glibc ``malloc_trim``; a no-op
    elsewhere). The cycle's worker threads (historian read, forecasts, solve, audit) leave freed
    memory in glibc's per-thread arenas, which a daemon running for months would otherwise keep."""
    if (lib := _libc()) is not None:
        lib.malloc_trim(0)


def cap_arenas(n: int = 2) -> bool:
    """At most ``n`` glibc malloc arenas from now on (``MALLOC_ARENA_MAX``; a no-op elsewhere,
    False). Each worker thread otherwise may get an arena of its own, and every new one raises
    the process's resident memory by a step that stays; call before the first worker thread."""
    lib = _libc()
    return lib is not None and bool(lib.mallopt(M_ARENA_MAX, n))


def routes_for(devices_and_maps) -> list:
    """A DeviceRoute per (device, point map): its writable points; heartbeat wrap from its type."""
    from prosumer_daemon.runtime.cycle import DeviceRoute

    routes = []
    for dev, pm in devices_and_maps:
        pts = frozenset(n for n, p in pm.points.items() if p.writable)
        hb = pm.points.get("heartbeat")
        mod = 2**16 if hb is not None and hb.type in ("UINT", "INT") else 2**32
        routes.append(DeviceRoute(dev, pts, mod))
    return routes


class FlexStage:
    """The envelope phase: FlexAgent (envelope + FlexService) and a FlexChannel; publishes the
    envelope and answers the channel's requests (``adapters.dso.pump``).

    With a ``historian`` the flexible power of the quarter hour before each cycle is metered
    (mean ``p_grid_kw`` − mean ``p_fix_kw``, the paper's P) and recorded for the requests being
    tracked or settled. With ``state_path`` the FlexService's requests and commitments are saved
    after every cycle (``adapters.atomic``) and restored at start-up, so a restart keeps what was
    accepted; an unreadable state file is set aside as ``<name>.bad-<UTC>`` with a logged error.
    """

    def __init__(self, site: SiteParams, mpc: MpcController, channel=None, site_id: str = "site",
                 latest_path: Path | None = None, historian=None,
                 state_path: Path | None = None, logger=None):
        import structlog

        from prosumer_daemon.simulation.flex_experiment import FlexAgent

        self.agent = FlexAgent(site, mpc, [], site_id=site_id)
        self.channel, self.latest_path = channel, latest_path
        self.historian = historian
        self.state_path = None if state_path is None else Path(state_path)
        self.log = logger if logger is not None else structlog.get_logger("prosumer.flex")
        self._save_failed = False
        if self.state_path is not None:
            self._restore()

    def _restore(self) -> None:
        import json
        from datetime import UTC

        path = self.state_path
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            self.agent.service.restore(doc)
        except FileNotFoundError:
            return
        except (OSError, ValueError, InputError) as err:
            bad = path.with_name(f"{path.name}.bad-{datetime.now(UTC):%Y%m%dT%H%M%SZ}")
            with contextlib.suppress(OSError):
                path.replace(bad)
            self.log.error("flex_state_unreadable", path=str(path), set_aside=str(bad),
                           error=str(err)[:500])
            return
        svc = self.agent.service
        self.agent.mpc.set_windows(self.agent._windows())
        self.log.info("flex_state_restored", path=str(path), commitments=len(svc.commitments),
                      windows=len(svc.windows()))

    def _save(self, now) -> None:
        import json

        from adapters.atomic import atomic_write

        self.agent.service.prune(now)
        try:
            self.state_path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(self.state_path, json.dumps(self.agent.service.snapshot()).encode())
        except OSError as err:  # the plan stands; the next cycle saves again (logged once)
            if not self._save_failed:
                self.log.warning("flex_state_save_failed", path=str(self.state_path),
                                 error=str(err)[:500])
            self._save_failed = True
            return
        if self._save_failed:
            self.log.info("flex_state_save_recovered", path=str(self.state_path))
        self._save_failed = False

    def _meter(self, t0_utc) -> None:
        """Record the metered flexible power of [t0 − 15 min, t0) while a request needs it."""
        svc = self.agent.service
        if not any(c.state in ("SCHEDULED", "STARTED") or (
                not c.reported and c.state != "REVOKED") for c in svc.commitments.values()):
            return
        start = t0_utc - timedelta(minutes=15)
        grid = self.historian.history("p_grid_kw", start, t0_utc)
        fix = self.historian.history("p_fix_kw", start, t0_utc)
        if grid and fix:
            p_flex = (sum(v for _, v in grid) / len(grid)) - (sum(v for _, v in fix) / len(fix))
            svc.record(start, p_flex, t0_utc)
        else:  # no meter reading: the interval is settled as MISSING
            svc.tick(t0_utc)

    def __call__(self, state, forecasts, plan, t0_utc, publish: bool):
        from adapters.dso.pump import pump

        if publish and self.historian is not None:
            self._meter(t0_utc)
        plan = self.agent.after_plan(state, forecasts, plan)
        env = self.agent.service.latest
        msg = env.message.model_dump(mode="json")
        if publish and self.channel is not None:
            self.channel.publish(msg)
            actions = pump(self.channel, self.agent.service, t0_utc)
            if any(a.detail == "ACCEPTED" for a in actions):
                self.agent.mpc.set_windows(self.agent._windows())
                # the last accepted request's verification plan holds every accepted window
                plan = self.agent.verified_plan or plan
        if publish and self.latest_path is not None:
            import json

            self.latest_path.write_text(json.dumps(msg, indent=1) + "\n")
        if publish and self.state_path is not None:
            self._save(t0_utc)
        return plan, {"envelope_id": str(env.id), "sequence": msg.get("sequence"),
                      "valid_from": msg.get("valid_from"), "valid_until": msg.get("valid_until"),
                      "upper_kwh_end": float(env.upper_kwh[-1]),
                      "lower_kwh_end": float(env.lower_kwh[-1]),
                      "baseline_kwh_end": float(env.baseline_cum_kwh[-1])}


def _log_to(path: Path, level: str = "INFO"):
    """structlog JSON lines (and stdlib logging) into ``path`` instead of stderr."""
    import logging

    import structlog

    from prosumer_daemon.runtime.logging import configure

    configure(json=True, level=level)
    fh = path.open("a", encoding="utf-8", buffering=1)
    structlog.configure(logger_factory=structlog.PrintLoggerFactory(file=fh))
    root = logging.getLogger()
    root.handlers = [logging.StreamHandler(fh)]
    for noisy in ("asyncua", "pymodbus"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    return fh


def _plain_opcua(pm):
    """The example PLC map without security (the simulated PLC offers None)."""
    return pm.without_security()


def demo_line(res, rec=None) -> str:
    """One line per cycle for the live view."""
    st = res.state
    rooms = "/".join(f"{v:.1f}" for v in st.t_room_c.values()) if st else "-"
    solve = "" if res.report is None else f"{res.report.wall_s:5.2f}s"
    n_ok = sum(s.ok for d in res.written.values() for s in d.values())
    n = sum(len(d) for d in res.written.values())
    ver = "ok" if res.written and all(res.verified.values()) else "--"
    grid = "" if rec is None else f" grid {rec.p_net_kw:+5.1f} kW"
    deg = f" degraded {len(res.degraded)}" if res.degraded else ""
    return (f"{res.t0_utc:%Y-%m-%d %H:%M}Z {res.level:<13} {solve:>6}  rooms {rooms} °C  "
            f"tank {st.t_dhw_c:4.1f} °C  bat {st.soc_bat_pct:4.1f} %  EV {st.soc_ev_pct:4.1f} %"
            f"{' plugged' if st.ev_connected else '        '}{grid}  written {n_ok}/{n} "
            f"read-back {ver}{deg}")


async def run_demo(out_dir: str | Path = "demo-output", days: float = 1.0, *,
                   cycles: int | None = None, seed: int | None = None, history_days: int = 7,
                   echo=print, faults: dict[int, str | list[str]] | None = None,
                   observe=None, timeseries: bool = True,
                   read_deadline_s: float = 30.0) -> dict:
    """The daemon end to end against the digital twin (see ``prosumer-daemon demo``).

    Real code paths: SqlHistorian on SQLite, SimOpcUaServer/SimModbusServer with OpcUaDevice/
    ModbusDevice, SqlAuditStore, FileChannel, the Cycle; only the trigger is simulated. The
    controller's models are identified from ``history_days`` of twin history under the
    rule-based controller (as the virtual experiment does). ``faults`` (cycle index → action
    ``kill_plc``, ``restart_plc``, ``freeze_inverter``, ``thaw_inverter``, ``restart_daemon``: a
    new daemon process — devices, guard, ladder, envelope stage from its state file) injects
    faults before that cycle, for tests; a value may be a list of actions, and an action may be
    a callable ``f(t0)`` (a test's own step). The soak (``run_chaos``)
    adds ``signal_<stale|missing|nan|out_of_range|flatline>:<signal>`` and ``signal_ok:<signal>``
    (historian rows of one signal), ``solver_fail`` / ``solver_timeout`` / ``solver_ok`` (the
    MPC's ``make_step`` raises SolverFailed / SolverTimeout), ``audit_fail`` / ``audit_ok`` (the
    audit store's ``append`` raises StorageError of that kind), ``historian_<down|slow|ok>``
    (the daemon's historian engine cannot connect / every query waits up to 1.5 × the read
    deadline, answered when the fault ends),
    ``net_<latency|reset|refuse>:<plc|inverter>`` and ``net_ok:<device>`` (the device's fault
    proxy; latency: 0.6 × its time-out each way), ``refuse:<device>:<point>:<reason>`` and
    ``refuse_ok:<device>`` (the simulated device refuses writes to one point: an OPC UA status
    name or a Modbus exception code), ``clock_jump`` (the cycle
    clock skips one slot; the plant runs that slot on local control) and ``kill_daemon`` (the
    process dies mid write batch and a new one starts). ``observe`` (chaos mode):
    called with ``("limits", point maps)`` once and ``("cycle", event dict)`` after each cycle;
    an exception escaping a cycle is then counted in the event instead of ending the run.
    ``read_deadline_s``: the cycle's read and forecast deadlines. ``timeseries=False`` (the
    soak) keeps no per-cycle KPI row (≈ 2 KB a cycle, which a soak
    would count as memory growth): no timeseries.csv and figures, kpis.json with counts only.
    Returns kpis.
    """
    import asyncio
    import json
    import time as _time
    from dataclasses import replace
    from datetime import timedelta

    import pandas as pd

    from adapters.dso.files import FileChannel
    from adapters.historian_sql import (
        SqlAuditStore,
        SqlHistorian,
        load_mapping,
        make_engine,
        write_measurements,
    )
    from adapters.journal import FileWriteJournal
    from adapters.modbus.device import ModbusDevice
    from adapters.opcua.device import OpcUaDevice
    from adapters.points import load_point_map
    from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
    from prosumer_daemon.forecasting.builder import ForecastBuilder, History
    from prosumer_daemon.runtime.cycle import Cycle, CycleOptions, cycle_id_for
    from prosumer_daemon.runtime.forecast_source import HistorianForecasts
    from prosumer_daemon.runtime.scheduler import SimulatedTrigger
    from prosumer_daemon.simulation import plant_link
    from prosumer_daemon.simulation.experiment import (
        STEP,
        _add_bands,
        _row,
        identify_site,
        run_history,
        state_from,
    )
    from prosumer_daemon.simulation.kpis import kpis
    from prosumer_daemon.simulation.reference_data import load_ev_sessions, load_inputs
    from prosumer_daemon.simulation.scenario_config import load_scenario
    from prosumer_daemon.simulation.twin import DigitalTwin, load_twin_config

    cap_arenas()
    wall0 = _time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("historian.sqlite", "audit.sqlite", "daemon.log.jsonl", "write-journal.json",
                  "flex-state.json"):
        (out / stale).unlink(missing_ok=True)
    logfile = _log_to(out / "daemon.log.jsonl")
    n_cycles = cycles if cycles is not None else int(round(days * 96))
    scn = load_scenario("nov-2021", seed=seed)
    start = scn.start_utc
    end = start + n_cycles * STEP
    scn = replace(scn, history_start_utc=start - timedelta(days=history_days), end_utc=end)
    site = load_site(scn.site_path)
    rooms = list(site.room_names)
    horizon = timedelta(minutes=sum(site.horizon.step_minutes))
    inputs = load_inputs(scn.history_start_utc - timedelta(days=8), end + horizon
                         + timedelta(days=1))
    sessions = load_ev_sessions(scn.history_start_utc - timedelta(days=2),
                                end + horizon + timedelta(days=1))
    twin = DigitalTwin(load_twin_config(scn.twin_path), scn.history_start_utc, inputs, sessions,
                       seed=scn.seed)
    # what the historian already holds: reference inputs before the history, then the twin's
    # measurements under the building's rule-based controller for ``history_days``
    hist = History(pd.date_range(inputs.index[0], inputs.index[-1], freq=STEP))
    pre = inputs.loc[: scn.history_start_utc - STEP]
    for col in ("p_fix_kw", "dhw_draw_l", "t_amb_c", "ghi_w_per_m2"):
        hist.data[col][: len(pre)] = pre[col].to_numpy(float)
    hist.data["p_pv_kw"][: len(pre)] = -twin.pv_available_kw(pre.index[0].to_pydatetime(),
                                                                len(pre))
    history = run_history(site, twin, scn, inputs, sessions, hist)
    ident = identify_site(site, history)
    site = ident.site
    (out / "identification.json").write_text(json.dumps(ident.report, indent=1) + "\n")
    i_start = hist.pos[pd.Timestamp(start)]
    engine = make_engine(f"sqlite:///{out / 'historian.sqlite'}")
    mapping = load_mapping(_repo_file("config/historian.example.yaml"))
    write_measurements(engine, mapping, plant_link.history_rows(
        hist.index[:i_start].to_pydatetime(), {c: hist.data[c][:i_start]
                                                 for c in History.COLUMNS}), create=True)
    # the daemon reads through its own engine (its own connections, as a separate process
    # would); the twin's data logger writes through ``engine``
    historian = SqlHistorian(make_engine(f"sqlite:///{out / 'historian.sqlite'}"), mapping)
    audit = SqlAuditStore(make_engine(f"sqlite:///{out / 'audit.sqlite'}"),
                          retention_days=400)
    builder = ForecastBuilder(site, scn.forecasts, scn.seed, inputs, sessions)
    forecasts = HistorianForecasts(builder, historian)
    mpc = MpcController(site)
    opc_map = _plain_opcua(load_point_map(_repo_file("config/points/plc-opcua.example.yaml")))
    mb_map = load_point_map(_repo_file("config/points/inverter-modbus.example.yaml"))
    rules = RuleBasedController(site)
    local = RuleBasedController(site)  # the PLC's own local control when it ignores us
    rows: list[dict] = []
    tracker = plant_link.DepartureTracker(site, builder.target)
    pv_max = mb_map.points["p_pv_limit_kw"].max
    async with SimOpcUaServer(opc_map) as plc, SimModbusServer(mb_map) as inv:
        maps = [plc.point_map, inv.point_map]
        daemon: dict = {"envelopes": 0}

        def start_daemon() -> None:
            """What a (re)started daemon process builds: devices, envelope stage (restoring the
            DSO state file), guard, ladder and cycle; the plant, PLCs and databases stay."""
            if "flex" in daemon:
                daemon["envelopes"] += daemon["flex"].agent.envelopes
            mpc.set_windows([])
            daemon["flex"] = FlexStage(site, mpc, FileChannel(out / "dso"), site_id="demo-site",
                                       latest_path=out / "envelope-latest.json",
                                       historian=historian, state_path=out / "flex-state.json")
            plc_dev = OpcUaDevice(plc.point_map)
            inv_dev = daemon["switch"] = _KillSwitch(
                ModbusDevice(inv.point_map.with_device(timeout_s=1.0)))
            daemon["cycle"] = Cycle(
                site, historian=historian, forecasts=forecasts, controller=mpc, rules=rules,
                guard=guard_for(site, maps),
                routes=routes_for([(plc_dev, plc.point_map), (inv_dev, inv.point_map)]),
                audit=audit, envelope=daemon["flex"],
                options=CycleOptions(site_id="demo-site", solve_deadline_s=30.0,
                                     read_deadline_s=read_deadline_s,
                                     forecast_deadline_s=read_deadline_s),
                journal=FileWriteJournal(out / "write-journal.json"))

        async def restart_daemon() -> None:
            await daemon["cycle"].close()
            # a new process starts with an empty heap: free the old daemon (its object graph is
            # cyclic, only the cyclic gc frees it) before the new one is built, so two never
            # coexist here and raise this process's memory high-water mark for good
            old = daemon.pop("flex")
            daemon["envelopes"] += old.agent.envelopes
            del old
            daemon.pop("cycle")
            daemon.pop("switch")
            gc.collect()
            start_daemon()

        start_daemon()
        last_hb: dict[str, int | None] = {"plc": None, "inv": None}
        step = {"i": 0}
        actions = {"kill_plc": plc.kill, "restart_plc": plc.restart,
                   "freeze_inverter": inv.freeze, "thaw_inverter": inv.thaw,
                   "restart_daemon": restart_daemon,
                   "kill_daemon": lambda: daemon.update(kill=True)}

        async def run_cycle(t0):
            """This slot's cycle; with ``kill`` pending, the process "dies" once the first
            device of the batch is written (the inverter's write never returns) and a new
            one starts. Returns (result or None, killed)."""
            if not daemon.pop("kill", False):
                return await daemon["cycle"].run(t0), False
            switch = daemon["switch"]
            switch.armed = True
            task = asyncio.ensure_future(daemon["cycle"].run(t0))
            hit = asyncio.ensure_future(switch.hit.wait())
            await asyncio.wait({task, hit}, return_when=asyncio.FIRST_COMPLETED)
            hit.cancel()
            if task.done():  # nothing was written this cycle (e.g. release): no kill
                switch.armed = False
                return task.result(), False
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await restart_daemon()
            return None, True
        chaos = _ChaosHooks(mpc, audit, engine, mapping, historian.engine, 1.5 * read_deadline_s)
        sims = {"plc": plc, "inverter": inv}
        if observe is not None:
            observe("limits", maps)

        async def skipped_slot(t0):
            """A slot without a daemon cycle (clock jump): the plant runs on local control."""
            meas = twin.measure()
            row_in = inputs.loc[pd.Timestamp(t0)]
            write_measurements(engine, mapping, chaos.filter_rows(plant_link.measurement_rows(
                t0, meas, row_in["t_amb_c"], row_in["ghi_w_per_m2"])))
            try:
                fc = forecasts(t0)
            except Exception:  # noqa: BLE001 — the local controller then idles
                fc = None
            fb = local.make_step(state_from(meas), fc).setpoints if fc is not None else None
            cmd = plant_link.TwinCommand(
                phi_sh_kw=dict(fb.phi_sh_kw) if fb else {}, dhw_on=bool(fb and fb.dhw_on),
                p_bat_kw=fb.p_bat_kw if fb else 0.0, p_ev_kw=fb.p_ev_kw if fb else 0.0)
            rec = twin.step(cmd, 15)
            write_measurements(engine, mapping, plant_link.step_rows(t0, rec))
            tracker.observe(t0, meas.truth or meas, rec)

        async def one(t0):
            act = (faults or {}).get(step["i"])
            idx = step["i"]
            step["i"] += 1
            t0 = t0 + chaos.offset
            for a in [act] if isinstance(act, str) else (act or []):
                if callable(a):  # a test's own step, given the slot
                    done = a(t0)
                    if asyncio.iscoroutine(done):
                        await done
                elif a in actions:
                    done = actions[a]()
                    if asyncio.iscoroutine(done):
                        await done
                elif a.startswith("refuse"):  # one device refuses one setpoint
                    dev, _, how = a.partition(":")[2].partition(":")
                    point, _, reason = how.partition(":")
                    sims[dev].accept() if a.startswith("refuse_ok") else sims[dev].refuse(
                        point, int(reason) if reason.isdigit() else reason)
                elif a.startswith("net_"):  # the fault proxy in front of one device
                    mode, _, dev = a.removeprefix("net_").partition(":")
                    sim = sims[dev]
                    await sim.network("pass" if mode == "ok" else mode,
                                      600.0 * sim.map.device.timeout_s)
                elif a == "clock_jump":
                    await skipped_slot(t0)
                    chaos.offset += STEP
                    t0 = t0 + STEP
                else:
                    chaos.apply(a, t0)
                    if a == "historian_ok":  # the slot is 15 min later: what the slow
                        await daemon["cycle"].settle(10.0)  # historian held has finished
            meas = twin.measure()
            row_in = inputs.loc[pd.Timestamp(t0)]
            write_measurements(engine, mapping, chaos.filter_rows(plant_link.measurement_rows(
                t0, meas, row_in["t_amb_c"], row_in["ghi_w_per_m2"])))
            crash, killed = None, False
            seen = {k: (sim.refused_writes, sim.write_counts.get("heartbeat", 0))
                    for k, sim in sims.items()}
            try:
                res, killed = await run_cycle(t0)
            except Exception as err:
                if observe is None:
                    raise
                crash, res = f"{type(err).__name__}: {err}", None
            trim_heap()
            if observe is not None:
                ev = chaos.event(idx, t0, res, crash)
                if killed:
                    ev.update(killed=True, cycle_id=cycle_id_for(t0, "demo-site"))
                refusals = sum(sim.refused_writes - seen[k][0] for k, sim in sims.items())
                beats = sum(sim.write_counts.get("heartbeat", 0) - seen[k][1]
                            for k, sim in sims.items())
                ev.update(device_refusals=refusals, hb_with_refusal=bool(refusals and beats))
                observe("cycle", ev)
            if res is None:
                res = _CrashedCycle(t0, "killed" if killed else "crash")
            try:
                pv = {n: await plc.get(n) for n, p in plc.map.points.items() if p.writable}
            except Exception:  # noqa: BLE001 — a killed PLC: the plant runs on local control
                pv = {"heartbeat": last_hb["plc"] or 0}
            iv = {n: inv.get(n) for n, p in inv.map.points.items() if p.writable}
            c_plc = plant_link.command_from_points(pv, rooms, t0, last_hb["plc"])
            c_inv = plant_link.command_from_points(iv, rooms, t0, last_hb["inv"], pv_max)
            last_hb["plc"], last_hb["inv"] = int(pv["heartbeat"]), int(iv["heartbeat"])
            fc = res.forecasts
            fb = local.make_step(state_from(meas), fc).setpoints if fc is not None else None
            plc_cmd = c_plc or (plant_link.TwinCommand(phi_sh_kw=dict(fb.phi_sh_kw),
                                                       dhw_on=fb.dhw_on) if fb else None)
            inv_cmd = c_inv or plant_link.TwinCommand(
                p_bat_kw=fb.p_bat_kw if fb else 0.0, p_ev_kw=fb.p_ev_kw if fb else 0.0)
            cmd = plant_link.TwinCommand(
                phi_sh_kw=dict(plc_cmd.phi_sh_kw) if plc_cmd else {}, dhw_on=bool(
                    plc_cmd and plc_cmd.dhw_on), p_bat_kw=inv_cmd.p_bat_kw,
                p_ev_kw=inv_cmd.p_ev_kw, p_pv_limit_kw=inv_cmd.p_pv_limit_kw)
            rec = twin.step(cmd, 15)
            write_measurements(engine, mapping, plant_link.step_rows(t0, rec))
            tracker.observe(t0, meas.truth or meas, rec)
            if timeseries:
                sp = plant_link.setpoints_from_command(cmd, t0)
                solve_s = res.report.wall_s if res.report is not None else float("nan")
                status = res.report.status if res.report is not None else "none"
                p_fc = float(fc.p_pv_kw[0]) if fc is not None else float("nan")
                row = _row(t0, rec, sp, row_in, res.level, solve_s, status, p_fc)
                row["plc_local_control"] = c_plc is None
                row["inverter_local_control"] = c_inv is None
                rows.append(row)
            echo(f"{t0:%Y-%m-%d %H:%M}Z CRASH {crash}" if crash else
                 f"{t0:%Y-%m-%d %H:%M}Z KILLED mid write batch; daemon restarted" if killed else
                 demo_line(res, rec))

        try:
            await SimulatedTrigger(start).serve(one, cycles=n_cycles)
        finally:
            await daemon["cycle"].close()
    k: dict = {}
    if timeseries:
        df = _add_bands(pd.DataFrame(rows), site)
        k = kpis(df, rooms, STEP.total_seconds() / 3600, tracker.departures)
    k["wall_s"] = _time.perf_counter() - wall0
    k["ev_departure_details"] = [d.__dict__ for d in tracker.departures]
    k["audit_records"] = audit.count()
    k["envelopes"] = daemon["envelopes"] + daemon["flex"].agent.envelopes
    (out / "kpis.json").write_text(json.dumps(k, indent=1) + "\n")
    if timeseries:
        df.to_csv(out / "timeseries.csv", index=False)
        _figures(df, rooms, out, f"demo: {start:%Y-%m-%d}, {n_cycles} cycles")
    logfile.close()
    import structlog

    structlog.reset_defaults()
    return {"controllers": {"mpc (demo)": {"kpis": k}}, "kpis": k, "out": str(out)}


def build_daemon(config: str | Path, *, dry_run: bool = False, suffix: str = ""):
    """The production Cycle from a daemon config (``runtime/daemon_config.py``): SqlHistorian
    and SqlAuditStore from the environment, one OPC UA / Modbus device per point map, the
    forecast table + historian persistence as forecasts, the file channel if configured."""
    from adapters.dso.channels import Channels
    from adapters.dso.files import FileChannel
    from adapters.ev_schedule import EvSchedule
    from adapters.historian_sql import SqlAuditStore, SqlHistorian, engine_from_env, load_mapping
    from adapters.journal import FileWriteJournal
    from adapters.points import load_point_map
    from prosumer_daemon.forecasting.builder import ForecastBuilder, ForecastSettings
    from prosumer_daemon.preflight import device_for, read_forecast_table
    from prosumer_daemon.runtime.cycle import Cycle, CycleOptions
    from prosumer_daemon.runtime.daemon_config import load_daemon_config
    from prosumer_daemon.runtime.forecast_source import HistorianForecasts
    from prosumer_daemon.runtime.scheduler import WallClock

    cfg = load_daemon_config(config)
    site = load_site(cfg.site)
    mapping = load_mapping(cfg.historian)
    c, a = mapping.connection, mapping.audit
    engine = engine_from_env(c.url, url_env=c.url_env, password_env=c.password_env,
                             credentials_env=c.credentials_env,
                             connect_timeout_s=c.connect_timeout_s)
    audit_engine = engine if a is None else engine_from_env(
        a.url, url_env=a.url_env, password_env=a.password_env, credentials_env=a.credentials_env,
        connect_timeout_s=a.connect_timeout_s)
    audit = SqlAuditStore(audit_engine, "prosumer_audit" if a is None else a.table,
                          retention_days=None if a is None else a.retention_days)
    historian = SqlHistorian(engine, mapping)
    table = read_forecast_table(cfg.forecast_table)
    builder = ForecastBuilder(site, ForecastSettings().for_table(), 0, table, [])
    maps = [load_point_map(p) for p in cfg.points]
    devices = [(device_for(pm), pm) for pm in maps]
    mpc = MpcController(site)
    channels, http = [], None
    if cfg.dso_folder is not None:
        channels.append(FileChannel(cfg.dso_folder))
    if cfg.dso_http is not None:
        http = http_api_for(cfg)
        channels.append(http[1])
    channel = None if not channels else channels[0] if len(channels) == 1 else Channels(channels)
    flex = FlexStage(site, mpc, channel, site_id=cfg.site_id, historian=historian,
                     state_path=cfg.flex_state)
    ev = EvSchedule(cfg.ev_schedule) if cfg.ev_schedule is not None else None
    cycle = Cycle(site, historian=historian,
                  forecasts=HistorianForecasts(builder, historian, ev_schedule=ev),
                  controller=mpc, rules=RuleBasedController(site), guard=guard_for(site, maps),
                  routes=routes_for(devices), audit=audit, envelope=flex,
                  options=CycleOptions(site_id=cfg.site_id, solve_deadline_s=cfg.solve_deadline_s,
                                       dry_run=dry_run, cycle_id_suffix=suffix),
                  journal=(FileWriteJournal(cfg.write_journal)
                           if cfg.write_journal is not None else None),
                  clock=WallClock())  # the lease is dated from the real clock, never from t0
    return cycle, cfg, http


def http_api_for(cfg):
    """The DSO HTTP API of a daemon config: ``(FastAPI app, HttpChannel)``; the token file is
    re-read when it changes (``FileTokens``)."""
    from adapters.dso.auth import FileTokens
    from adapters.dso.http_api import create_app
    from adapters.dso.http_channel import HttpChannel

    h = cfg.dso_http
    channel = HttpChannel(cfg.site_id, max_pending=h.max_pending,
                          max_pending_bytes=h.max_pending_bytes)
    app = create_app(channel, FileTokens(h.site_tokens_file), max_body_bytes=h.max_body_bytes,
                     docs=h.docs)
    return app, channel


def once(config: str | Path, *, dry_run: bool = False, at: datetime | None = None):
    """One cycle now (or planned for ``at``: a replay of the historian's data; heartbeat and
    lease still come from the real clock). A dry run first checks every device read-only
    (``preflight.check_devices``) and returns ``(result, device rows)``; otherwise
    ``(result, [])``."""
    import asyncio
    from datetime import UTC

    from prosumer_daemon.preflight import check_devices
    from prosumer_daemon.runtime.scheduler import current_slot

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

    return asyncio.run(go())


def once_summary(res, device_rows=()) -> str:
    """What a cycle wrote (or, in a dry run, would write), per device and point: the value read
    back only where a read-back happened."""
    from prosumer_daemon.preflight import is_problem

    lines = [f"cycle {res.cycle_id}: level {res.level} ({res.reason}); setpoints from "
             f"{res.source or 'nothing'}" + (" — DRY RUN, nothing written" if res.dry_run else "")]
    for row in device_rows:
        if is_problem(row):
            lines.append(f"  device {row.device} {row.point} ({row.address}): {row.status}")
    if device_rows and not any(is_problem(r) for r in device_rows):
        lines.append(f"  devices: every mapped point verified ({len(device_rows)} points)")
    for k, v in res.degraded.items():
        lines.append(f"  degraded {k}: {v}")
    for a in res.adjustments:
        lines.append(f"  guard: {a}")
    for name, v in sorted(res.values.items()):
        got = []
        for d, st in res.written.items():
            if name in st:
                s = st[name]
                back = "" if s.value is None else f" (read back {s.value})"
                got.append(f"{d}: {'ok' if s.ok else s.error}{back}")
        if not got:
            got = ["would write" if res.dry_run else "not written"]
        lines.append(f"  {name:<22} {v!s:>12}  " + "; ".join(got))
    for d, e in res.device_errors.items():
        lines.append(f"  device {d}: {e}")
    if res.lease_withheld:
        lines.append("  heartbeat and lease NOT written: a setpoint was refused "
                     "(the PLCs take over when the lease runs out)")
    lines.append("  timings " + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in
                                          res.timings_s.items()))
    return "\n".join(lines)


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

    from prosumer_daemon.forecasting.builder import ForecastBuilder, ForecastSettings
    from prosumer_daemon.runtime.health import Notifier, write_status
    from prosumer_daemon.runtime.logging import configure
    from prosumer_daemon.runtime.reload import ConfigReloader
    from prosumer_daemon.runtime.scheduler import SLOT, CycleScheduler, current_slot

    configure(json=True)
    cap_arenas()
    cycle, cfg, http = build_daemon(config)
    reloader = ConfigReloader(cfg.site)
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
            cycle.envelope_stage.agent.site = site
            cycle.envelope_stage.agent._problems = {}  # envelope bound problems of the old site

    async def one(t0):
        if period_s is not None:  # accelerated: consecutive quarter hours from the first fire
            t0 = planned[-1] + SLOT if planned else current_slot(t0)
            planned.append(t0)
        r = reloader.poll()
        if r.reloaded:
            apply_site(reloader.current(), r.structural)
        res = await cycle.run(t0)
        trim_heap()
        notifier.status(f"cycle {res.cycle_id}: {res.level}")
        if cfg.status_file is not None:
            try:
                write_status(cfg.status_file, last_cycle_utc=t0, fallback_level=res.level,
                             sources={"historian": not any(
                                 "unavailable" in v for v in res.degraded.values()),
                                 **{f"device:{d}": d not in res.device_errors
                                    for d in (r.device.name for r in cycle.routes)},
                                 "audit": bool(res.audit_ok)},
                             extra={"cycle_id": res.cycle_id, "degraded": sorted(res.degraded),
                                    **({"dso_http_port": http_port[0]} if http_port[0] else {})})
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
            await cycle.close()

    return asyncio.run(main())


# --- the soak (issue 6): fault hooks for run_demo, run_chaos ---------------------------------


class _CrashedCycle:
    """Stands in for the CycleResult of a cycle that raised or whose process was killed (the
    plant runs that slot on local control)."""

    def __init__(self, t0, level: str = "crash"):
        self.t0_utc, self.level, self.forecasts, self.report = t0, level, None, None


class _KillSwitch:
    """A field device whose next write, once ``armed``, never returns (sets ``hit``): where the
    demo's daemon "dies" mid write batch."""

    def __init__(self, inner):
        import asyncio

        self.inner, self.armed, self.hit = inner, False, asyncio.Event()

    def __getattr__(self, name):
        return getattr(self.inner, name)

    async def write(self, values):
        import asyncio

        if self.armed:
            self.armed = False
            self.hit.set()
            await asyncio.Event().wait()
        return await self.inner.write(values)


class _ChaosHooks:
    """The soak's fault injection inside ``run_demo``: wraps the MPC's ``make_step`` and the audit
    store's ``append`` (both pass through while no fault is active), rewrites or deletes one
    signal's historian rows, fails or slows the daemon's historian engine (``reader``: its
    connect raises, or each query first waits up to ``slow_s``), and keeps the clock offset of clock
    jumps."""

    def __init__(self, mpc, audit, engine, mapping, reader, slow_s: float):
        import sqlite3
        import threading
        from datetime import timedelta

        import sqlalchemy as sa

        from prosumer_daemon.errors import SolverFailed, SolverTimeout, StorageError

        self.offset = timedelta(0)
        self.solver: str | None = None
        self.audit_down: str | None = None  # the StorageError kind while the store fails
        self.historian_down = False
        self.reader = reader
        self.answering = threading.Event()  # cleared while the historian is slow
        self.answering.set()
        self.signals: dict[str, list] = {}  # signal → [kind, held value]
        self.engine, self.mapping = engine, mapping
        solve, append = mpc.make_step, audit.append

        def make_step(state, forecasts):
            if self.solver == "fail":
                raise SolverFailed("chaos: injected solver failure")
            if self.solver == "timeout":
                raise SolverTimeout("chaos: injected solver time-out (no incumbent)")
            return solve(state, forecasts)

        def append_record(record):
            if self.audit_down:
                raise StorageError(f"chaos: injected {self.audit_down}", kind=self.audit_down,
                                   operation="audit append")
            return append(record)

        def connect(*_args):
            if self.historian_down:
                raise sqlite3.OperationalError("unable to open database file (chaos)")

        def execute(*_args):
            self.answering.wait(slow_s)  # at once unless slow

        mpc.make_step = make_step
        audit.append = append_record
        sa.event.listen(reader, "do_connect", connect)
        sa.event.listen(reader, "before_cursor_execute", execute)

    def apply(self, action: str, t0) -> None:
        name, _, arg = action.partition(":")
        if name in ("solver_fail", "solver_timeout", "solver_ok"):
            self.solver = {"solver_fail": "fail", "solver_timeout": "timeout"}.get(name)
        elif name in ("audit_fail", "audit_ok"):
            self.audit_down = (arg or "disk_full") if name == "audit_fail" else None
        elif name in ("historian_down", "historian_slow", "historian_ok"):
            self.historian_down = name == "historian_down"
            (self.answering.clear if name == "historian_slow" else self.answering.set)()
            if self.historian_down:
                self.reader.dispose()  # pooled connections go too: every connect must fail
        elif name == "signal_ok":
            self.signals.pop(arg, None)
        elif name.startswith("signal_"):
            kind = name.removeprefix("signal_")
            if kind not in ("stale", "missing", "nan", "out_of_range", "flatline"):
                raise ValueError(f"unknown fault action {action!r}")
            self.signals[arg] = [kind, None]
            if kind in ("stale", "missing"):
                from datetime import timedelta

                sig = self.mapping.signals[arg]
                keep = sig.max_age + timedelta(minutes=15) if kind == "stale" \
                    else timedelta(days=3)
                self._delete_since(arg, t0 - keep)
        else:
            raise ValueError(f"unknown fault action {action!r}")

    def _delete_since(self, signal: str, cutoff) -> None:
        import sqlalchemy as sa

        from adapters.historian_sql.writer import tables_for

        sig = self.mapping.signals[signal]
        tcfg = self.mapping.tables[sig.table]
        table = tables_for(self.mapping)[1][sig.table]
        with self.engine.begin() as conn:
            conn.execute(sa.delete(table).where(table.c[tcfg.tag_column] == sig.tag,
                                                table.c[tcfg.time_column] > cutoff))

    def filter_rows(self, rows: list) -> list:
        """The twin's measurement rows with the active signal faults applied."""
        from datetime import timedelta

        if not self.signals:
            return rows
        out = []
        for t, values in rows:
            values = dict(values)
            for signal, st in self.signals.items():
                kind = st[0]
                if signal not in values:
                    continue
                if kind in ("stale", "missing"):
                    values.pop(signal)
                elif kind == "nan":
                    values[signal] = float("nan")
                elif kind == "out_of_range":
                    hi = self.mapping.signals[signal].max
                    values[signal] = 7.0 if hi is None else hi + 50.0
                elif kind == "flatline":
                    if st[1] is None:  # a stuck sensor: its value repeated, rows back-filled
                        st[1] = float(values[signal])
                        fl = self.mapping.signals[signal].flatline
                        n = (fl.samples or 24) if fl is not None else 24
                        out += [(t - timedelta(seconds=k), {signal: st[1]})
                                for k in range(n, 0, -1)]
                    values[signal] = st[1]
            out.append((t, values))
        return out

    def event(self, i: int, t0, res, crash: str | None) -> dict:
        if res is None:
            return {"i": i, "t0": t0.timestamp(), "cycle_id": None, "level": None,
                    "audit_ok": None, "storage_fault": bool(self.audit_down), "written": {},
                    "refused": 0, "crash": crash}
        return {"i": i, "t0": t0.timestamp(), "cycle_id": res.cycle_id, "level": res.level,
                "audit_ok": res.audit_ok, "storage_fault": bool(self.audit_down),
                "written": {d: {p: s.value for p, s in st.items() if s.ok}
                            for d, st in res.written.items()},
                "refused": sum(not s.ok for st in res.written.values() for s in st.values()),
                "degraded": sorted(res.degraded), "crash": crash,
                "healthy": bool(res.level == "mpc" and res.writes_ok and not res.degraded
                                and res.audit_ok is not False)}


CHAOS_READ_DEADLINE_S = 2.0  # the soak's read/forecast deadline (a slow historian exceeds it)


async def run_chaos(out_dir: str | Path = "chaos-output", cycles: int = 2000, seed: int = 0, *,
                    history_days: int = 1, echo=print, every: int = 50) -> dict:
    """The soak: ``run_demo`` for ``cycles`` accelerated cycles with a seeded random fault
    schedule (``runtime/chaos.py``); returns the figures (also the ``--json`` document)."""
    import json
    import sqlite3
    import time as _time
    from dataclasses import asdict

    from prosumer_daemon.runtime import chaos as ch

    wall0 = _time.perf_counter()
    schedule = ch.make_schedule(cycles, seed)
    events: list[dict] = []
    rss: list[float] = []
    limits: dict = {}

    def observe(kind: str, data) -> None:
        if kind == "limits":
            limits.update(ch.limits_from_maps(data))
            return
        # what soak_metrics needs: the written values are checked here, once, and not kept
        # (≈ 1 KB a cycle the soak would count as memory growth)
        data["unsafe"] = ch.unsafe_writes(data.pop("written", None) or {}, limits)
        events.append(data)
        rss.append(ch.rss_mb())
        if echo is not None and (data["crash"] or len(events) % every == 0):
            echo(f"cycle {len(events)}/{cycles}: level {data['level']}, rss {rss[-1]:.0f} MB"
                 + (f", CRASH {data['crash']}" if data["crash"] else ""))

    await run_demo(out_dir, cycles=cycles, seed=seed, history_days=history_days,
                   echo=lambda _line: None, faults=ch.fault_actions(schedule), observe=observe,
                   timeseries=False, read_deadline_s=CHAOS_READ_DEADLINE_S)
    with sqlite3.connect(Path(out_dir) / "audit.sqlite") as db:
        payloads = {cid: json.loads(p) for cid, p in
                    db.execute("select cycle_id, payload from prosumer_audit")}
    m = ch.soak_metrics(events, schedule, payloads, limits, rss_mb=rss)
    m["refused_point_writes"] = sum(e["refused"] for e in events)
    m.update(seed=seed, wall_s=round(_time.perf_counter() - wall0, 1),
             schedule=[asdict(f) for f in schedule])
    return m
