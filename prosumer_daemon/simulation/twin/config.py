"""The twin's YAML file → validated pydantic models (``twin.schema``) → ``TwinParams``.

Schema and units: ``config/twin.example.yaml`` (documented field by field). Read and reported by
the shared loader ``prosumer_daemon.yamlconfig``: every problem at once in one ``ConfigError``,
each as ``<yaml.path[i].field> (line N): <message> (got <value>)``; ``ConfigError.problems``
holds ``(where, message)`` pairs; keys written twice are refused. Checks that span
sections (room names referenced by adjacency, windows, airing and the initial state; tank layer
indices; the PWM period against the time step) run once every field is valid.

Public API: :func:`load_twin_config`, :func:`parse_twin_config`.
"""

from __future__ import annotations

from pathlib import Path

from prosumer_daemon.simulation.twin import params as tp
from prosumer_daemon.simulation.twin.schema import (
    ActuationCfg,
    CopCfg,
    StorageCfg,
    TwinCfg,
)
from prosumer_daemon.yamlconfig import (
    Loc,
    Problem,
    YamlDocument,
    document,
    read_yaml,
    validate,
)

# --------------------------------------------------------------------------------- cross checks


def _cross_checks(c: TwinCfg) -> list[tuple[Loc, str]]:
    out: list[tuple[Loc, str]] = []
    names = [r.name for r in c.rooms]
    known = set(names)
    for i, n in enumerate(names):
        if n in names[:i]:
            msg = f"duplicate room name (also rooms[{names.index(n)}])"
            out.append((("rooms", i, "name"), msg))

    def room_ref(loc: Loc, name: str) -> None:
        if name not in known:
            out.append((loc, f"unknown room; rooms are {', '.join(names)}"))

    for i, a in enumerate(c.adjacency):
        for j, n in enumerate(a.rooms):
            room_ref(("adjacency", i, "rooms", j), n)
        if a.rooms[0] == a.rooms[1]:
            out.append((("adjacency", i, "rooms"), "must name two different rooms"))
    for i, e in enumerate(c.windows.events):
        room_ref(("windows", "events", i, "room"), e.room)
        if e.end <= e.start:
            out.append((("windows", "events", i, "to"), "must be later than from"))
    if (a := c.windows.airing) is not None:
        for j, n in enumerate(a.rooms):
            room_ref(("windows", "airing", "rooms", j), n)
        if a.duration_min[1] < a.duration_min[0]:
            out.append((("windows", "airing", "duration_min"), "needs [shortest, longest]"))
        if a.between[1] <= a.between[0]:
            out.append((("windows", "airing", "between"), "needs [from, to] with from < to"))
    if (60 * c.twin.pwm_period_min) % c.twin.dt_s:
        out.append((("twin", "pwm_period_min"), f"must be a multiple of dt_s ({c.twin.dt_s} s)"))
    lo, hi = c.dhw.heat_pump.condenser_layers
    if not 0 <= lo <= hi < c.dhw.layers:
        out.append((("dhw", "heat_pump", "condenser_layers"),
                    f"needs [lo, hi] with 0 ≤ lo ≤ hi < layers ({c.dhw.layers})"))
    if c.dhw.top_sensor_layer is not None and not 0 <= c.dhw.top_sensor_layer < c.dhw.layers:
        out.append((("dhw", "top_sensor_layer"), f"must be in [0, {c.dhw.layers - 1}]"))
    if c.dhw.t_tap_c <= c.dhw.t_cold_c:
        out.append((("dhw", "t_tap_c"), "must be above t_cold_c"))
    for key in ("t_room_c", "t_slab_c"):
        v = getattr(c.initial, key)
        if isinstance(v, dict):
            for n in v:
                room_ref(("initial", key, n), n)
            if key == "t_room_c" and (miss := [n for n in names if n not in v]):
                out.append((("initial", key), f"lacks the rooms {', '.join(miss)}"))
    if isinstance(c.initial.t_dhw_c, list) and len(c.initial.t_dhw_c) != c.dhw.layers:
        out.append((("initial", "t_dhw_c"), f"needs one value or {c.dhw.layers} (one per layer)"))
    return out


# ----------------------------------------------------------------------------------- conversion


def _cop(c: CopCfg) -> tp.CopParams:
    return tp.CopParams(**c.model_dump())


def _act(c: ActuationCfg) -> tp.ActuationError:
    return tp.ActuationError(**c.model_dump())


def _storage(c: StorageCfg) -> tp.StorageTwinParams:
    return tp.StorageTwinParams(**c.model_dump())


def _per_room(v: float | dict[str, float] | None, names: list[str]) -> dict[str, float] | None:
    if v is None:
        return None
    return {n: float(v) for n in names} if not isinstance(v, dict) else dict(v)


def to_twin_params(c: TwinCfg) -> tp.TwinParams:
    """The validated schema as the twin's frozen dataclasses."""
    names = [r.name for r in c.rooms]
    rooms = tuple(
        tp.RoomTwinParams(**{**r.model_dump(exclude={"glazing"}),
                             "glazing": tuple(tp.Glazing(g.aperture_m2, g.azimuth_deg)
                                              for g in r.glazing)})
        for r in c.rooms)
    sh = c.space_heating
    hp = c.dhw.heat_pump
    airing = None
    if (a := c.windows.airing) is not None:
        airing = tp.AiringParams(tuple(a.rooms), a.events_per_day, a.duration_min[0],
                                 a.duration_min[1], a.between[0], a.between[1], a.ua_kw_per_k)
    tank_fields = c.dhw.model_dump(exclude={"heat_pump"})
    ini = c.initial
    return tp.TwinParams(
        name=c.twin.name,
        timezone=c.twin.timezone,
        dt_s=c.twin.dt_s,
        pwm_period_min=c.twin.pwm_period_min,
        rooms=rooms,
        adjacency=tuple(tp.Adjacency(a.rooms[0], a.rooms[1], a.ua_kw_per_k)
                        for a in c.adjacency),
        t_boundary_c=c.t_boundary_c,
        occupancy=tp.OccupancyParams(tuple(c.occupancy.weekday), tuple(c.occupancy.weekend),
                                     c.occupancy.daily_variation_std),
        window_events=tuple(tp.WindowEvent(e.room, e.start, e.end, e.ua_kw_per_k)
                            for e in c.windows.events),
        airing=airing,
        space_heating=tp.SpaceHeatingTwinParams(
            cop=_cop(sh.cop), phi_max_kw=sh.phi_max_kw, p_aux_kw=sh.p_aux_kw,
            supply_mode=sh.supply_mode, panel_delta_k=sh.panel_delta_k,
            heating_curve=tp.HeatingCurve(**sh.heating_curve.model_dump()),
            min_on_min=sh.min_on_min, actuation=_act(sh.actuation)),
        dhw=tp.TankTwinParams(**tank_fields, heat_pump=tp.DhwHeatPumpParams(
            condenser_layers=hp.condenser_layers, phi_nominal_kw=hp.phi_nominal_kw,
            cop=_cop(hp.cop), t_cond_ref_c=hp.t_cond_ref_c, t_source_ref_c=hp.t_source_ref_c,
            capacity_per_k_cond=hp.capacity_per_k_cond,
            capacity_per_k_source=hp.capacity_per_k_source, source=hp.source,
            t_cutout_c=hp.t_cutout_c, cutout_hysteresis_k=hp.cutout_hysteresis_k,
            actuation=_act(hp.actuation))),
        battery=_storage(c.battery),
        ev=_storage(c.ev),
        pv=tp.PvTwinParams(**c.pv.model_dump()),
        sensors=tp.SensorNoise(**c.sensors.model_dump()),
        grid_target=tp.GridTargetParams(**c.grid_target.model_dump()),
        initial=tp.InitialState(
            t_room_c=_per_room(ini.t_room_c, names),
            t_slab_c=_per_room(ini.t_slab_c, names),
            t_dhw_c=tuple(ini.t_dhw_c) if isinstance(ini.t_dhw_c, list) else ini.t_dhw_c,
            soc_bat_pct=ini.soc_bat_pct, soc_ev_pct=ini.soc_ev_pct),
    )


# ---------------------------------------------------------------------------------------- loading


def _parse(doc: YamlDocument) -> tp.TwinParams:
    def checks(cfg: TwinCfg) -> list[Problem]:
        return [doc.at(loc, msg) for loc, msg in _cross_checks(cfg)]

    return to_twin_params(validate(doc, TwinCfg, "twin configuration", checks=checks))


def parse_twin_config(data: dict, source: str = "<dict>") -> tp.TwinParams:
    """Validate an already-loaded mapping (same rules as the file, without line numbers)."""
    return _parse(document(data, source))


def load_twin_config(path: str | Path) -> tp.TwinParams:
    """Read, validate and convert the twin YAML file; ``ConfigError`` lists every problem."""
    return _parse(read_yaml(path))
