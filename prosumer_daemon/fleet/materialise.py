"""Each building's full configuration as files: ``site.yaml``, ``twin.yaml``, ``scenario.yaml``
and its input tables, derived from the base site and twin by the building's parameters only
(never a tuned baseline or a changed twin model: the twin's physics and the baselines' rules
are the same for every building; only the configuration varies).

How a parameter reaches the files (base = the base site / twin, the paper's building):

* rooms: room ``i`` copies base room ``i mod n`` (names ``r01`` …); twin capacities, panel power,
  glazing and internal gains × ``size_scale``; its heat losses to outdoors and the corridor ×
  ``size_scale × insulation_scale``, glazing × ``glazing_scale``; the controller's first-order
  model is derived from the *base site's* coefficients by the same rules (C = Δt/b, UA =
  (1 − a)·C/Δt, A_eff = e_irr/b; a = 1 − Δt·UA/C, b = Δt/C, e_amb = 1 − a, e_irr = b·A_eff), so
  the site file keeps the base's deliberate mismatch with the twin; adjacent rooms in a chain;
* heat pump: the twin's thermal capacity, the site's electrical limit at the site's COP;
* tank: volume; jacket loss × (V/V₀)^(2/3); the site's tank model from C = V·4.186/3600;
* battery: capacity and power (a 0-kWh battery is a stub: the site schema needs a positive
  capacity, so the controller sees 0.01 kWh / 0.01 kW and the twin's inverter delivers 0 kW;
  without a battery there is no grid-target inverter: ``flex.grid_target_mode: false``);
* EV: capacity and charger; its sessions are the shipped ones moved by ``ev_shift_h``, trips ×
  ``ev_trip_scale``; without an EV no sessions (the car never connects);
* PV: the twin's DC rating (AC 90 %), tilt and azimuth; the site's irradiance regression ×
  kWp/kWp₀ and the array geometry;
* load and hot water: the shipped profiles × scale, moved by the shift; weather and carbon
  intensity the shipped ones (one table for the fleet); a building's own ``data`` tables
  replace them.

``BuildingFiles`` is what a worker needs (the texts) and what is saved under
``DIR/buildings/<id>/``; ``config_hash`` identifies it for resumed runs.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from prosumer_daemon.errors import ConfigError
from prosumer_daemon.fleet.spec import BuildingSpec, FleetPlan
from prosumer_daemon.simulation.reference_data import (
    DATA_END_UTC,
    DATA_START_UTC,
    load_ev_sessions,
    load_inputs,
)
from prosumer_daemon.yamlconfig import read_yaml

DT_H = 0.25  # the model step of the derived coefficients [h]
NO_BATTERY_KWH = 0.01  # the site schema's smallest honest stand-in for "no battery"
#: files of every building folder (the data tables only when generated or given)
CONFIGS = ("site.yaml", "twin.yaml", "scenario.yaml")


@dataclass(frozen=True)
class BuildingFiles:
    """One building's files, relative to the run folder (``buildings/<id>/…``, ``inputs/…``)."""

    building: str
    files: dict[str, str]
    controllers: tuple[str, ...]
    instants_utc: tuple[str, ...]
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def folder(self) -> str:
        return f"buildings/{self.building}"

    @property
    def scenario(self) -> str:
        return f"{self.folder}/scenario.yaml"

    @property
    def config_hash(self) -> str:
        h = hashlib.sha256()
        for name in sorted(self.files):
            h.update(name.encode() + b"\0" + self.files[name].encode() + b"\0")
        h.update(json.dumps([self.controllers, self.instants_utc]).encode())
        return h.hexdigest()[:16]

    def write(self, root: Path) -> None:
        for name, text in self.files.items():
            write_text_atomic(root / name, text)


def write_text_atomic(path: Path, text: str) -> None:
    """``text`` into ``path`` by a rename (a reader sees the old file or the new one)."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() and path.read_text(encoding="utf-8") == text:
        return
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _yaml(path: Path) -> dict:
    return read_yaml(path).data  # the shared loader: a missing or broken file is a ConfigError


def _dump(doc: dict, header: str) -> str:
    body = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=100)
    return "".join(f"# {line}\n" for line in header.splitlines()) + body


def _r(v: float, digits: int = 6) -> float:
    return float(round(float(v), digits))


# ------------------------------------------------------------------------------------- site

def site_doc(base: dict, b: BuildingSpec, base_twin: dict) -> dict:
    """The building's site configuration (module doc)."""
    s = copy.deepcopy(base)
    s["site"] = {**s.get("site", {}), "name": f"{s.get('site', {}).get('name', 'site')} "
                 f"({b.id})"}
    templates = base["rooms"]
    k = b.size_scale
    rooms = []
    for i in range(b.rooms):
        t = templates[i % len(templates)]
        m = t["model"]
        c = DT_H / m["b_k_per_kw"] * k
        ua = (1.0 - m["a"]) * (DT_H / m["b_k_per_kw"]) / DT_H * k * b.insulation_scale
        a_eff = m.get("e_irr_k_per_w_m2", 0.0) / m["b_k_per_kw"] * k * b.glazing_scale
        a = 1.0 - DT_H * ua / c
        bb = DT_H / c
        room = {"name": room_name(i), "model": {
            "a": _r(a, 8), "b_k_per_kw": _r(bb, 8), "e_amb": _r(1.0 - a, 8),
            "e_irr_k_per_w_m2": _r(bb * a_eff, 10), "c_k": _r(m.get("c_k", 0.0), 8)}}
        if t.get("phi_max_kw") is not None:
            room["phi_max_kw"] = _r(t["phi_max_kw"] * k, 4)
        room["comfort"] = copy.deepcopy(t["comfort"])
        rooms.append(room)
    s["rooms"] = rooms
    sh = s["space_heating"]
    sh["p_max_kw"] = _r(heat_pump_kw_th(b) / sh["cop"], 4)
    # tank: C from the volume, the jacket loss with the surface
    d = s["dhw"]
    dm = d["model"]
    v0 = float(base_twin["dhw"]["volume_l"])
    c0 = DT_H / dm["b_k_per_kw"]
    ua0 = (1.0 - dm["a"]) * c0 / DT_H
    c = b.tank_l * 4.186 / 3600.0
    ua = ua0 * (b.tank_l / v0) ** (2.0 / 3.0)
    a = 1.0 - DT_H * ua / c
    plant_room = dm.get("c_k", 0.0) / (1.0 - dm["a"]) if dm["a"] < 1 else 0.0
    d["model"] = {**dm, "a": _r(a, 8), "b_k_per_kw": _r(DT_H / c, 6),
                  "e_k_per_l": _r(dm["e_k_per_l"] * v0 / b.tank_l, 6),
                  "c_k": _r((1.0 - a) * plant_room, 6)}
    bat = s["battery"]
    if b.battery_kwh > 0:
        p = battery_kw(b)
        bat.update(capacity_kwh=_r(b.battery_kwh, 4), p_ch_max_kw=_r(p, 4), p_ds_max_kw=_r(p, 4))
    else:
        bat.update(capacity_kwh=NO_BATTERY_KWH, p_ch_max_kw=NO_BATTERY_KWH,
                   p_ds_max_kw=NO_BATTERY_KWH)
        s["flex"] = {**s.get("flex", {}), "grid_target_mode": False}
    s["ev"].update(capacity_kwh=_r(b.ev_capacity_kwh, 4), p_ch_max_kw=_r(b.ev_kw, 4),
                   p_ds_max_kw=_r(b.ev_kw, 4))
    pv = s["pv"]
    kwp0 = float(base_twin["pv"]["p_dc0_kw"]) or 1.0
    pv["beta1_kw_per_w_m2"] = _r(pv["beta1_kw_per_w_m2"] * b.pv_kwp / kwp0, 8)
    pv["beta0_kw"] = _r(pv.get("beta0_kw", 0.0) * b.pv_kwp / kwp0, 6)
    pv["beta2_kw_per_c"] = _r(pv.get("beta2_kw_per_c", 0.0) * b.pv_kwp / kwp0, 6)
    if pv.get("array") is not None:
        pv["array"] = {**pv["array"], "tilt_deg": b.pv_tilt_deg, "azimuth_deg": b.pv_azimuth_deg}
    devices = (sh["p_max_kw"] + d["p_max_kw"] + bat["p_ch_max_kw"] + b.ev_kw
               + abs(pv["beta1_kw_per_w_m2"]) * 1000.0)
    s["grid"] = {**s["grid"], "big_m_kw": float(max(s["grid"]["big_m_kw"],
                                                    10 * np.ceil((1.5 * devices + 3 * b.load_scale)
                                                                 / 10)))}
    return s


def room_name(i: int) -> str:
    return f"r{i + 1:02d}"


def heat_pump_kw_th(b: BuildingSpec) -> float:
    return b.heat_pump_kw_th if b.heat_pump_kw_th is not None else 2.0 * b.rooms * b.size_scale


def battery_kw(b: BuildingSpec) -> float:
    return b.battery_kw if b.battery_kw is not None else max(1.0, b.battery_kwh * 5.0 / 17.5)


# ------------------------------------------------------------------------------------- twin

def twin_doc(base: dict, b: BuildingSpec) -> dict:
    """The building's twin configuration (module doc)."""
    t = copy.deepcopy(base)
    t["twin"] = {**t["twin"], "name": f"{t['twin'].get('name', 'twin')} ({b.id})"}
    templates = base["rooms"]
    k = b.size_scale
    rooms, origin = [], {}
    for i in range(b.rooms):
        src = templates[i % len(templates)]
        r = copy.deepcopy(src)
        r["name"] = room_name(i)
        origin[r["name"]] = src["name"]
        for key in ("c_air_kwh_per_k", "c_slab_kwh_per_k", "ua_air_slab_kw_per_k",
                    "internal_gain_peak_kw", "phi_on_kw"):
            if key in r:
                r[key] = _r(r[key] * k)
        for key in ("ua_air_amb_kw_per_k", "ua_slab_amb_kw_per_k", "ua_air_boundary_kw_per_k"):
            if key in r:
                r[key] = _r(r[key] * k * b.insulation_scale)
        r["glazing"] = [{**g, "aperture_m2": _r(g["aperture_m2"] * k * b.glazing_scale, 4)}
                        for g in r.get("glazing", [])]
        rooms.append(r)
    t["rooms"] = rooms
    ua_adj = (base.get("adjacency") or [{"ua_kw_per_k": 0.02}])[0]["ua_kw_per_k"]
    t["adjacency"] = [{"rooms": [room_name(i), room_name(i + 1)], "ua_kw_per_k": _r(ua_adj * k)}
                      for i in range(b.rooms - 1)]
    win = base.get("windows") or {}
    events = []
    if b.window_events:
        for name, src in origin.items():
            events += [{**e, "room": name} for e in win.get("events", []) if e["room"] == src]
    t["windows"] = {"events": events}
    if win.get("airing"):
        t["windows"]["airing"] = {**win["airing"], "rooms": [r["name"] for r in rooms]}
    t["space_heating"] = {**t["space_heating"], "phi_max_kw": _r(heat_pump_kw_th(b), 4)}
    v0 = float(base["dhw"]["volume_l"])
    t["dhw"] = {**t["dhw"], "volume_l": _r(b.tank_l, 3),
                "ua_kw_per_k": _r(base["dhw"]["ua_kw_per_k"] * (b.tank_l / v0) ** (2 / 3), 8)}
    bat = t["battery"]
    if b.battery_kwh > 0:
        p = battery_kw(b)
        ratio = bat["capacity_kwh"] / 17.5  # usable share of the nameplate in the base twin
        bat.update(capacity_kwh=_r(b.battery_kwh * ratio, 4), p_ch_max_kw=_r(p, 4),
                   p_ds_max_kw=_r(p, 4))
    else:
        bat.update(capacity_kwh=NO_BATTERY_KWH, p_ch_max_kw=0.0, p_ds_max_kw=0.0)
    t["ev"].update(capacity_kwh=_r(b.ev_capacity_kwh, 4), p_ch_max_kw=_r(b.ev_kw, 4),
                   p_ds_max_kw=_r(b.ev_kw, 4))
    t["pv"] = {**t["pv"], "p_dc0_kw": _r(b.pv_kwp, 4),
               "p_ac0_kw": _r(max(0.1, 0.9 * b.pv_kwp), 4),
               "tilt_deg": b.pv_tilt_deg, "azimuth_deg": b.pv_azimuth_deg}
    ini = t.get("initial") or {}
    for key in ("t_room_c", "t_slab_c"):
        v = ini.get(key)
        if isinstance(v, dict):
            ini[key] = {name: v[src] for name, src in origin.items() if src in v}
    return t


# ----------------------------------------------------------------------------------- tables

def needed_utc(plan: FleetPlan, horizon_min: int) -> tuple[pd.Timestamp, pd.Timestamp]:
    """[first, last) of the tables: a day before the history to a horizon and a day past the
    test period (``scenario_data.needed_range``), whole quarter hours."""
    first = pd.Timestamp(plan.history_start_utc - timedelta(days=1))
    last = pd.Timestamp(plan.end_utc + timedelta(minutes=horizon_min) + timedelta(days=1))
    return first, last


def _series_csv(values: pd.Series, column: str) -> str:
    times = values.index.strftime("%Y-%m-%dT%H:%M:%SZ")
    rows = [f"{t},{v:.6g}" for t, v in zip(times, values.to_numpy(float), strict=True)]
    return f"time,{column}\n" + "\n".join(rows) + "\n"


def _shifted(col: pd.Series, hours: float, first, last, what: str) -> pd.Series:
    steps = int(round(hours * 4))
    out = col.shift(steps).loc[first: last - pd.Timedelta(minutes=15)]
    if out.isna().any() or len(out) == 0:
        raise ConfigError(f"{what}: the shipped profile moved by {hours:g} h does not cover "
                          f"{first.isoformat()} … {last.isoformat()}")
    return out


def shared_tables(plan: FleetPlan, horizon_min: int) -> dict[str, str]:
    """``inputs/weather.csv`` and ``inputs/carbon.csv`` of the fleet (the shipped 2021 data)."""
    first, last = needed_utc(plan, horizon_min)
    if first < pd.Timestamp(DATA_START_UTC) or last > pd.Timestamp(DATA_END_UTC):
        return {}
    df = load_inputs(first.to_pydatetime(), last.to_pydatetime())
    times = df.index.strftime("%Y-%m-%dT%H:%M:%SZ")
    w = [f"{t},{a:.4g},{g:.6g}" for t, a, g in zip(times, df["t_amb_c"], df["ghi_w_per_m2"],
                                                     strict=True)]
    return {"inputs/weather.csv": "time,t_amb_c,ghi_w_per_m2\n" + "\n".join(w) + "\n",
            "inputs/carbon.csv": _series_csv(df["ci_g_per_kwh"], "ci_g_per_kwh")}


_REFERENCE: dict[str, pd.DataFrame] = {}


def _reference() -> pd.DataFrame:
    if "inputs" not in _REFERENCE:
        _REFERENCE["inputs"] = load_inputs(DATA_START_UTC, DATA_END_UTC)
    return _REFERENCE["inputs"]


def building_tables(plan: FleetPlan, b: BuildingSpec, horizon_min: int) -> dict[str, str]:
    """The building's load, hot-water and EV tables (the shipped ones scaled and shifted), or
    copies of its own (``data``), as ``file name → text`` inside its folder."""
    out: dict[str, str] = {}
    own = b.data
    first, last = needed_utc(plan, horizon_min)
    ref = None
    for key, column, scale, shift in (("load", "p_fix_kw", b.load_scale, b.load_shift_h),
                                      ("hot_water", "dhw_draw_l", b.hot_water_scale,
                                       b.hot_water_shift_h)):
        if own is not None and getattr(own, key) is not None:
            out[f"{key}.csv"] = Path(getattr(own, key)).read_text(encoding="utf-8")
            continue
        ref = _reference() if ref is None else ref
        col = _shifted(ref[column], shift, first, last, f"building {b.id}: {key}") * scale
        out[f"{key}.csv"] = _series_csv(col, column)
    for key in ("weather", "carbon"):
        if own is not None and getattr(own, key) is not None:
            out[f"{key}.csv"] = Path(getattr(own, key)).read_text(encoding="utf-8")
    if own is not None and own.ev_sessions is not None:
        out["ev_sessions.csv"] = Path(own.ev_sessions).read_text(encoding="utf-8")
    elif b.ev:
        shift = timedelta(hours=b.ev_shift_h)
        sessions = load_ev_sessions(first.to_pydatetime() - timedelta(days=2) - shift,
                                    last.to_pydatetime() - shift)
        rows = []
        for s in sessions:
            arr, dep = s.arrival_utc + shift, s.departure_utc + shift
            if dep <= first or arr >= last:
                continue
            rows.append(f"{arr:%Y-%m-%dT%H:%M:%SZ},{dep:%Y-%m-%dT%H:%M:%SZ},"
                        f"{s.trip_kwh * b.ev_trip_scale:.3f}")
        out["ev_sessions.csv"] = "arrival,departure,trip_kwh\n" + "".join(r + "\n" for r in rows)
    return out


# -------------------------------------------------------------------------------- building

def scenario_doc(plan: FleetPlan, b: BuildingSpec, tables: dict[str, str]) -> dict:
    def where(key: str) -> str:
        return f"{key}.csv" if f"{key}.csv" in tables else f"../../inputs/{key}.csv"

    data = {"weather": where("weather"), "carbon": where("carbon"), "load": where("load"),
            "hot_water": where("hot_water")}
    if "ev_sessions.csv" in tables:
        data["ev_sessions"] = "ev_sessions.csv"
    data["timezone"] = b.data.timezone if b.data is not None else "UTC"
    return {"name": f"{plan.name}/{b.id}",
            "description": f"fleet {plan.name}, building {b.id}",
            "timezone": plan.timezone, "start": plan.start.isoformat(), "days": plan.days,
            "history_start": plan.history_start.isoformat(), "site": "site.yaml",
            "twin": "twin.yaml", "seed": int(b.seed if b.seed is not None else 0),
            "identify": plan.identify, "data": data}


def horizon_minutes(site: dict) -> int:
    h = site.get("horizon") or {}
    blocks = h.get("steps") or ([h["uniform"]] if h.get("uniform") else
                                [{"count": 4, "minutes": 15}, {"count": 12, "minutes": 30},
                                 {"count": 17, "minutes": 60}])
    return int(sum(bl["count"] * bl["minutes"] for bl in blocks))


def materialise(plan: FleetPlan) -> tuple[dict[str, str], list[BuildingFiles]]:
    """The fleet's shared tables and every building's files (nothing written)."""
    base_site, base_twin = _yaml(plan.base_site), _yaml(plan.base_twin)
    horizon = horizon_minutes(base_site)
    shared = shared_tables(plan, horizon)
    out = []
    for b in plan.buildings:
        params = b.model_dump(mode="json", exclude={"data"})
        params.update(heat_pump_kw_th=heat_pump_kw_th(b),
                      battery_kw=battery_kw(b) if b.battery_kwh > 0 else 0.0)
        header = (f"Materialised by `prosumer-daemon fleet`: fleet {plan.name}, building "
                  f"{b.id}\n" + json.dumps(params, sort_keys=True))
        tables = building_tables(plan, b, horizon)
        if (("weather.csv" not in tables or "carbon.csv" not in tables)
                and not shared):
            raise ConfigError(f"building {b.id}: no weather/carbon table covers the period")
        folder = f"buildings/{b.id}"
        files = {f"{folder}/site.yaml": _dump(site_doc(base_site, b, base_twin), header),
                 f"{folder}/twin.yaml": _dump(twin_doc(base_twin, b), header),
                 f"{folder}/scenario.yaml": _dump(scenario_doc(plan, b, tables), header)}
        files.update({f"{folder}/{name}": text for name, text in tables.items()})
        for name, text in shared.items():
            key = Path(name).stem
            if f"{key}.csv" not in tables:
                files[name] = text
        out.append(BuildingFiles(b.id, files, plan.controllers,
                                 tuple(t.isoformat() for t in plan.instants_utc), params))
    return shared, out


def check_building(root: Path, bf: BuildingFiles) -> None:
    """Load the written building through the project's own loaders (ConfigError naming the
    building and the file's YAML path and line on any problem)."""
    from prosumer_daemon.config import load_site_config
    from prosumer_daemon.simulation.scenario_config import load_scenario
    from prosumer_daemon.simulation.twin import load_twin_config

    try:
        scn = load_scenario(str(root / bf.scenario))
        load_site_config(scn.site_path)
        load_twin_config(scn.twin_path)
    except ConfigError as err:
        raise ConfigError(f"building {bf.building}: {err}", err.problems) from err
