"""The virtual testbed: the digital twin behind the daemon's own ports, and the one closed loop
in which every virtual experiment (``simulate``, ``demo``, ``chaos``, the flexibility runs) drives
the production ``runtime.Cycle``.

Per 15-min slot (``ClosedLoop.slot``):

1. the building's data logger writes the sensors at t0 (``plant_link.measurement_rows``) to the
   historian sink;
2. the daemon's cycle runs (read → estimate → forecast → solve → envelope → guard → write →
   record) against that historian and the field devices;
3. each device's PLC program takes the values the daemon wrote — or, when the heartbeat stalled
   or the lease ran out, the building's own rule-based control — and the twin runs the slot on
   the merged command;
4. the slot's metered means go to the sink (``plant_link.step_rows``) and one row to the
   per-step table.

In-process port implementations for speed (``simulate``): ``TwinHistorian`` (the historian,
filled by the loop) and ``NullLog``; the field devices come from the composition root
(``adapters.sim.memory_device`` in process, or the simulated OPC UA / Modbus servers of ``demo``).
No IO here.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import pandas as pd

from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.domain.bands import bands_at
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Setpoints
from prosumer_daemon.domain.signals import PlantState
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.forecasting.builder import History
from prosumer_daemon.ports import Sample
from prosumer_daemon.simulation import plant_link
from prosumer_daemon.simulation.twin import DigitalTwin, StepRecord, TwinCommand

#: what the historian of the virtual building keeps per 15-min step (forecast inputs + meter)
HISTORY_COLUMNS = (*History.COLUMNS, "p_grid_kw")


class NullLog:
    """A structlog-like logger that drops everything (the experiment's cycles are not logged)."""

    def bind(self, **_kw) -> NullLog:
        return self

    def _drop(self, *_a, **_kw) -> None:
        return None

    debug = info = warning = error = exception = critical = _drop


class TwinHistorian:
    """The ``Historian`` port over the twin's data logger: ``write(rows)`` as the logger does
    (``plant_link`` rows), ``latest`` the newest value of each signal, ``history`` a 15-min
    column between two times. ``hist`` is the same data as the forecasters' ``History``."""

    def __init__(self, hist: History):
        self.hist = hist
        for col in HISTORY_COLUMNS:
            hist.data.setdefault(col, np.full(len(hist.index), np.nan))
        self._latest: dict[str, tuple[datetime, float | bool]] = {}

    def write(self, rows: Iterable[plant_link.Row]) -> None:
        hist = self.hist
        for t, values in rows:
            i = hist.pos.get(pd.Timestamp(t))
            for k, v in values.items():
                if v is None:
                    continue
                self._latest[k] = (t, v)
                if i is not None and k in hist.data:
                    hist.data[k][i] = float(v)

    def latest(self, signals: Sequence[str], now_utc: datetime) -> dict[str, Sample]:
        out = {}
        for s in signals:
            t, v = self._latest.get(s, (None, None))
            out[s] = (Sample(s, t, None, "missing") if v is None
                      else Sample(s, t, float(v) if not isinstance(v, bool) else v))
        return out

    def history(self, signal: str, start_utc: datetime, end_utc: datetime
                ) -> list[tuple[datetime, float]]:
        hist = self.hist
        col = hist.data.get(signal)
        if col is None:
            return []
        a = hist.index.searchsorted(pd.Timestamp(start_utc))
        b = hist.index.searchsorted(pd.Timestamp(end_utc))
        return [(hist.index[i].to_pydatetime(), float(col[i])) for i in range(a, b)
                if np.isfinite(col[i])]


@dataclass
class PlantDevice:
    """One PLC or inverter as the plant sees it: its writable points and how to read the
    values the daemon left there (None: the device is down, its program runs local control).
    ``p_pv_max_kw``: the inverter's rating (a PV limit at it means "no limit")."""

    name: str
    points: frozenset[str]
    values: Callable[[], Awaitable[Mapping[str, float | bool | int] | None]]
    p_pv_max_kw: float | None = None


@dataclass
class Field:
    """The field devices of one virtual building: what the cycle writes (``routes``, through
    ``guard``) and what the plant's PLC programs read (``plant``)."""

    routes: list
    guard: object
    plant: list[PlantDevice]


#: builds the field devices for a site (the composition root's choice: in process or servers)
FieldFactory = Callable[[SiteParams], Field]


def state_from(meas) -> PlantState:
    return PlantState(t_room_c=dict(meas.t_room_c), t_dhw_c=meas.t_dhw_avg_c,
                      soc_bat_pct=meas.soc_bat_pct, soc_ev_pct=meas.soc_ev_pct,
                      ev_connected=bool(meas.ev_connected))


def local_points(sp: Setpoints | None, rooms: Iterable[str]) -> dict[str, float | bool]:
    """The local controller's setpoints as point values (None: everything idle)."""
    if sp is None:
        return {**{f"phi_sh_{r}_kw": 0.0 for r in rooms}, "dhw_on": False, "p_bat_kw": 0.0,
                "p_ev_kw": 0.0}
    return {**{f"phi_sh_{r}_kw": float(v) for r, v in sp.phi_sh_kw.items()},
            "dhw_on": bool(sp.dhw_on), "p_bat_kw": float(sp.p_bat_kw),
            "p_ev_kw": float(sp.p_ev_kw)}


def step_row(t0: datetime, rec: StepRecord, cmd: TwinCommand, inputs_row, fallback: str,
             solve_s: float, status: str, p_pv_fc: float) -> dict:
    """One row of the per-step table (what the plant did, and what it was told)."""
    row = {
        "start_utc": t0, "ci_g_per_kwh": float(inputs_row["ci_g_per_kwh"]),
        "t_amb_c": float(inputs_row["t_amb_c"]), "ghi_w_per_m2": float(inputs_row["ghi_w_per_m2"]),
        "p_sh_kw": rec.p_sh_kw, "p_dhw_kw": rec.p_dhw_kw, "phi_dhw_kw": rec.phi_dhw_kw,
        "dhw_on_cmd": float(cmd.dhw_on), "t_dhw_c": rec.t_dhw_avg_c,
        "t_dhw_top_c": rec.t_dhw_top_c, "dhw_draw_l": rec.dhw_draw_l,
        "soc_bat_pct": rec.soc_bat_pct, "p_bat_kw": rec.p_bat_kw, "p_bat_cmd_kw": cmd.p_bat_kw,
        "soc_ev_pct": rec.soc_ev_pct, "p_ev_kw": rec.p_ev_kw, "p_ev_cmd_kw": cmd.p_ev_kw,
        "ev_connected": rec.ev_connected_frac, "p_pv_kw": rec.p_pv_kw,
        "p_pv_forecast_kw": p_pv_fc, "p_fix_kw": rec.p_fix_kw, "p_net_kw": rec.p_net_kw,
        "p_gtb_kw": rec.p_gtb_kw, "p_btg_kw": rec.p_btg_kw,
        "p_flex_kw": rec.p_net_kw - rec.p_fix_kw, "solve_s": solve_s, "status": status,
        "fallback": fallback,
    }
    for r, v in rec.t_room_c.items():
        row[f"t_room_c.{r}"] = v
        row[f"phi_sh_kw.{r}"] = rec.phi_sh_kw[r]
        row[f"phi_sh_plan_kw.{r}"] = float(cmd.phi_sh_kw.get(r, 0.0))
        row[f"window_open.{r}"] = float(rec.window_open_frac.get(r, 0.0))  # share of the step
    return row


def add_bands(df: pd.DataFrame, site: SiteParams) -> pd.DataFrame:
    """The comfort bands at each step's end, as columns (``t_room_lo_c.<room>`` …)."""
    ends = pd.DatetimeIndex(df["start_utc"]) + QUARTER_HOUR
    for rm in site.rooms:
        lo, hi = bands_at(rm.band, ends, site.timezone)
        df[f"t_room_lo_c.{rm.name}"], df[f"t_room_hi_c.{rm.name}"] = lo, hi
    lo, hi = bands_at(site.dhw.band, ends, site.timezone)
    df["t_dhw_lo_c"], df["t_dhw_hi_c"] = lo, hi
    return df


class ClosedLoop:
    """The plant side of one virtual building (module doc): the twin, its data logger
    (``sink``), the devices' PLC programs and the building's own rule-based control.

    ``slot(t0, run_cycle)`` runs one quarter hour; ``run_cycle(t0)`` is the daemon's cycle
    (returns a ``CycleResult``, or None when no cycle ran — a killed process). ``baseline``:
    the name of the rule-based controller when it is the cycle's controller (its level is
    reported under that name)."""

    def __init__(self, site: SiteParams, twin: DigitalTwin, inputs: pd.DataFrame,
                 sink: Callable[[list], None], devices: Sequence[PlantDevice],
                 *, baseline: str = "", keep_rows: bool = True):
        self.site, self.twin, self.inputs, self.sink = site, twin, inputs, sink
        self.devices = list(devices)
        self.rooms = list(site.room_names)
        self.local = RuleBasedController(site)  # the PLC's own control when it ignores us
        self.tracker = plant_link.DepartureTracker(
            site, site.ev.departure_soc_pct if site.ev.departure_soc_pct is not None else 80.0)
        self.baseline, self.keep_rows = baseline, keep_rows
        self.rows: list[dict] = []
        self._last_hb: dict[str, int | None] = {d.name: None for d in self.devices}
        self.last: tuple | None = None  # (result, record, command, local control by device)

    def measure(self, t0: datetime):
        """The sensors at t0, logged."""
        meas = self.twin.measure()
        row_in = self.inputs.loc[pd.Timestamp(t0)]
        self.sink(plant_link.measurement_rows(t0, meas, row_in["t_amb_c"],
                                              row_in["ghi_w_per_m2"]))
        return meas

    async def command(self, t0: datetime, meas, forecasts) -> tuple[TwinCommand, dict]:
        """The merged command of every device's PLC program: the daemon's values where its
        heartbeat moved and its lease holds, else the local control's. Also returns
        ``{device: True if on local control}``."""
        local_sp = None
        merged: dict[str, float | bool | int] = {}
        local: dict[str, bool] = {}
        pv_max = None
        for dev in self.devices:
            try:
                values = await dev.values()
            except Exception:  # noqa: BLE001 — a dead device: its program runs local control
                values = None
            ok = values is not None and plant_link.in_control(values, t0,
                                                              self._last_hb[dev.name])
            if values is not None and values.get("heartbeat") is not None:
                self._last_hb[dev.name] = int(values["heartbeat"])
            local[dev.name] = not ok
            if dev.p_pv_max_kw is not None:
                pv_max = dev.p_pv_max_kw
            if ok:
                merged.update({k: v for k, v in values.items() if k in dev.points})
                continue
            if local_sp is None and forecasts is not None:
                local_sp = self.local.make_step(state_from(meas), forecasts).setpoints
            own = local_points(local_sp, self.rooms)
            merged.update({k: v for k, v in own.items() if k in dev.points})
        return plant_link.command_from_values(merged, self.rooms, pv_max), local

    async def slot(self, t0: datetime, run_cycle) -> StepRecord:
        meas = self.measure(t0)
        res = await run_cycle(t0)
        return await self.finish(t0, meas, res)

    async def finish(self, t0: datetime, meas, res, forecasts=None) -> StepRecord:
        """The plant's half of the slot after the cycle ``res`` (None: no cycle ran); the local
        control plans on ``forecasts`` (default: the cycle's)."""
        fc = forecasts if forecasts is not None or res is None else res.forecasts
        cmd, local = await self.command(t0, meas, fc)
        rec = self.twin.step(cmd, 15)
        self.sink(plant_link.step_rows(t0, rec))
        self.tracker.observe(t0, meas.truth or meas, rec)
        self.last = (res, rec, cmd, local)
        if self.keep_rows:
            level = "crash" if res is None else res.level
            if self.baseline and level == "mpc":
                level = self.baseline
            rep = None if res is None else res.report
            row = step_row(t0, rec, cmd, self.inputs.loc[pd.Timestamp(t0)], level,
                           rep.wall_s if rep is not None else float("nan"),
                           rep.status if rep is not None else "none",
                           float(fc.p_pv_kw[0]) if fc is not None else float("nan"))
            for name, on_local in local.items():
                row[f"local_control.{name}"] = on_local
            self.rows.append(row)
        return rec

    def table(self) -> pd.DataFrame:
        return add_bands(pd.DataFrame(self.rows), self.site)
