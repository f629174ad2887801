"""Offline commands: ``plan``, ``identify``, ``simulate`` (the virtual experiment), ``envelope``
and the file-channel ``dso-emulator``. Each reads its inputs, runs the core and writes its
outputs; no daemon state."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from prosumer_daemon.app.wiring import (
    build_controller,
    load_site,
    memory_field,
)
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts


def plan_from_scenario(config: str | Path, t0_utc: datetime, *, mode: str | None = None,
                       t_room_c: float | None = None, t_dhw_c: float = 50.0,
                       soc_bat_pct: float = 50.0, soc_ev_pct: float = 50.0) -> Plan:
    """One MPC step at ``t0_utc`` on the shipped scenario with perfect forecasts."""
    site = load_site(config)
    fc = reference_forecasts(site, t0_utc)
    st = default_state(site, fc, t_room_c=t_room_c, t_dhw_c=t_dhw_c, soc_bat_pct=soc_bat_pct,
                       soc_ev_pct=soc_ev_pct)
    return build_controller(site, "mpc", mode).make_step(st, fc)

def identify_from_csv(history_csv: str | Path, mapping_yaml: str | Path) -> dict:
    """Fit room/tank models from a history table with a user mapping; returns the YAML document
    (site-config ``model`` blocks plus each fit's k-step RMSE)."""
    import pandas as pd

    from prosumer_daemon.errors import DataError
    from prosumer_daemon.identification.mapping import load_mapping, roles
    from prosumer_daemon.identification.thermal import identify_room, identify_tank

    m = load_mapping(mapping_yaml)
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
             grid_target: bool | None = None, oracle: tuple[str, ...] | None = None,
             forecast_settings: dict | None = None, progress=None) -> dict:
    """Run the virtual experiment and write kpis.json, timeseries.csv and figures.

    ``oracle`` (the realistic MPC's forecasts taken from the truth) and ``forecast_settings``
    (``ForecastSettings`` fields) override the scenario's, for ablations.

    One controller: files in ``out_dir``; several (``--compare``): ``out_dir/<controller>/`` plus
    ``comparison.json``. Returns the comparison document.
    """
    import json
    from dataclasses import replace

    from prosumer_daemon.simulation.experiment import BASELINES, run_experiment
    from prosumer_daemon.simulation.kpis import reduction_pct, reductions
    from prosumer_daemon.simulation.scenario_config import load_scenario
    from prosumer_daemon.simulation.twin import load_twin_config

    scn = load_scenario(scenario, start=start, days=days, seed=seed, oracle=oracle)
    if forecast_settings:
        scn = replace(scn, forecasts=replace(scn.forecasts, **forecast_settings))
    site = load_site(scn.site_path)
    if grid_target is not None:  # the inverter's grid-target mode on/off for this run
        site = replace(site, flex=replace(site.flex, grid_target_mode=grid_target))
    twin_params = load_twin_config(scn.twin_path)
    from prosumer_daemon.simulation.flex_experiment import RandomDso

    rnd = RandomDso(dso_random, seed=scn.seed, boundary=dso_boundary) if dso_random else None
    exp = run_experiment(scn, site, twin_params, controllers, field=memory_field,
                         flex_requests=flex_requests, random_dso=rnd, progress=progress)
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
    # the headline baseline is the stronger of the two (lower storage-corrected emission)
    red = reductions({name: run.kpis for name, run in exp.runs.items()}, BASELINES)
    stronger = next((e["stronger_baseline"] for e in red.values() if "stronger_baseline" in e),
                    None)
    base = None if stronger is None else exp.runs[stronger]
    if stronger is not None:
        doc["stronger_baseline"] = stronger
    for name, run in exp.runs.items():
        folder = out if len(exp.runs) == 1 else out / name
        folder.mkdir(parents=True, exist_ok=True)
        k = dict(run.kpis)
        k["wall_s"] = run.wall_s
        k["ev_departure_details"] = [d.__dict__ for d in run.departures]
        (folder / "kpis.json").write_text(json.dumps(k, indent=1) + "\n")
        run.timeseries.to_csv(folder / "timeseries.csv", index=False)
        figures(run.timeseries, rooms, folder, f"{scn.name}: {name}",
                accepted_windows(run.stage))
        entry = {"kpis": k, **red[name]}
        if base is not None:  # the average footprint, vs the stronger baseline
            bf, cf = base.kpis["avg_footprint_g_per_kwh"], k["avg_footprint_g_per_kwh"]
            entry["footprint_reduction_vs_stronger_pct"] = (
                reduction_pct(cf, bf) if bf and cf else None)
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

def figures(df, rooms, folder: Path, title: str, dso_windows=()) -> None:
    """The run's figures; ``dso_windows`` (start_utc, end_utc, power_kw) are shaded."""
    try:
        from prosumer_daemon.simulation.plots import write_figures
    except ImportError:  # plots need matplotlib
        return
    write_figures(df, rooms, folder, title, dso_windows=dso_windows)


def accepted_windows(stage) -> list[tuple]:
    """The DSO windows an envelope stage accepted (revoked ones left out), for the figures."""
    if stage is None:
        return []
    from prosumer_daemon.flex.messages import ActivationState

    return sorted((c.start, c.end, c.request.power_kw)
                  for c in stage.agent.service.commitments.values()
                  if c.state is not ActivationState.REVOKED)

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

    from prosumer_daemon.errors import ConfigError
    from prosumer_daemon.simulation.dso_folder import FileDso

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
