"""Pure glue between the digital twin and the daemon's real IO paths (demo and tests).

* ``measurement_rows`` / ``step_rows`` / ``history_rows``: what the building's historian would
  hold, as ``(t_utc, {signal: canonical value})`` rows for ``write_measurements``. Instantaneous
  measurements are stamped at the measuring time; a 15-min step's means and totals (load, PV,
  DHW draw) at the step's **start** (as the virtual experiment's ``History``).
  ``t_dhw_c`` is the tank's *mean* temperature (the controller's state).
* ``in_control`` / ``command_from_values``: the values the PLC and
  inverter hold → the ``TwinCommand`` the plant executes — unless the PLC's own safety logic
  (DESIGN §6) ignores the supervisor: the heartbeat did not move or the lease
  (``valid_until_epoch_s``) has run out.
* ``DepartureTracker``: EV departures with the reachability rule of the virtual experiment.
No IO, no adapters.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime

import numpy as np

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.simulation.kpis import EvDeparture
from prosumer_daemon.simulation.twin import StepRecord, TwinCommand, TwinMeasurement

Row = tuple[datetime, dict[str, float | bool | None]]


def measurement_rows(t_utc: datetime, meas: TwinMeasurement, t_amb_c: float,
                     ghi_w_per_m2: float) -> list[Row]:
    """The sensors at ``t_utc`` (rooms, tank, SOCs, plug) plus the weather station."""
    values: dict = {f"t_room_c.{r}": float(v) for r, v in meas.t_room_c.items()}
    values.update(t_dhw_c=float(meas.t_dhw_avg_c), soc_bat_pct=float(meas.soc_bat_pct),
                  soc_ev_pct=float(meas.soc_ev_pct), ev_connected=bool(meas.ev_connected),
                  t_amb_c=float(t_amb_c), ghi_w_per_m2=float(ghi_w_per_m2))
    return [(t_utc, values)]


def step_rows(t_start_utc: datetime, rec: StepRecord) -> list[Row]:
    """One step's metered means (stamped at the step start); ``p_grid_kw`` is the grid meter
    (import positive)."""
    return [(t_start_utc, {"p_fix_kw": float(rec.p_fix_kw), "p_pv_kw": float(rec.p_pv_kw),
                           "dhw_draw_l": float(rec.dhw_draw_l),
                           "p_grid_kw": float(rec.p_net_kw)})]


def history_rows(index: Iterable[datetime], columns: Mapping[str, Iterable[float]]) -> list[Row]:
    """Rows from column arrays on ``index`` (NaN entries left out)."""
    cols = {k: np.asarray(list(v), float) for k, v in columns.items()}
    rows = []
    for i, t in enumerate(index):
        vals = {k: float(a[i]) for k, a in cols.items() if np.isfinite(a[i])}
        if vals:
            rows.append((t, vals))
    return rows


def in_control(values: Mapping[str, float | bool | int], now_utc: datetime,
               previous_heartbeat: int | None) -> bool:
    """Does the PLC follow the supervisor? Its heartbeat moved since ``previous_heartbeat`` and
    the lease (``valid_until_epoch_s``) has not run out at ``now_utc`` (DESIGN §6)."""
    hb = values.get("heartbeat")
    until = values.get("valid_until_epoch_s")
    if hb is None or until is None or (previous_heartbeat is not None
                                       and int(hb) == int(previous_heartbeat)):
        return False
    return float(until) > now_utc.timestamp()


def command_from_values(values: Mapping[str, float | bool | int], rooms: Iterable[str],
                        p_pv_max_kw: float | None = None) -> TwinCommand:
    """Point values (of every device) → the TwinCommand the plant executes; a PV limit at the
    inverter's maximum means "no limit"; ``p_flex_target_kw`` counts only with
    ``flex_target_enable``, the grid caps only with ``grid_limit_enable`` (a cap at its
    point's maximum is no cap)."""
    pv = values.get("p_pv_limit_kw")
    if pv is not None and p_pv_max_kw is not None and float(pv) >= p_pv_max_kw - 1e-6:
        pv = None
    target = values.get("p_flex_target_kw") if values.get("flex_target_enable") else None
    caps = values.get("grid_limit_enable")
    imp = values.get("p_import_cap_kw") if caps else None
    exp = values.get("p_export_cap_kw") if caps else None
    return TwinCommand(
        phi_sh_kw={r: float(values.get(f"phi_sh_{r}_kw", 0.0)) for r in rooms},
        dhw_on=bool(values.get("dhw_on", False)), p_bat_kw=float(values.get("p_bat_kw", 0.0)),
        p_ev_kw=float(values.get("p_ev_kw", 0.0)),
        p_pv_limit_kw=None if pv is None else float(pv),
        p_flex_target_kw=None if target is None else float(target),
        battery_self_consumption=bool(values.get("battery_self_consumption", False)),
        p_import_cap_kw=None if imp is None else float(imp),
        p_export_cap_kw=None if exp is None else float(exp))


@dataclass
class DepartureTracker:
    """EV departures of a closed-loop run, with the virtual experiment's reachability rule
    (enough plugged-in time at full power from the arrival SOC)."""

    site: SiteParams
    target_soc_pct: float
    arrival: tuple[datetime, float] | None = None

    def __post_init__(self) -> None:
        self.departures: list[EvDeparture] = []

    def observe(self, t0: datetime, truth: TwinMeasurement, rec: StepRecord) -> None:
        ev = self.site.ev
        if truth.ev_connected and self.arrival is None:
            self.arrival = (t0, float(truth.soc_ev_pct))
        for t_dep, soc in rec.ev_departures:
            reachable = True
            if self.arrival is not None:
                hours = (t_dep - self.arrival[0]).total_seconds() / 3600.0
                need = max(self.target_soc_pct - self.arrival[1], 0.0) / 100.0 \
                    * ev.capacity_kwh / ev.eta_ch
                reachable = need <= ev.p_ch_max_kw * hours
            self.departures.append(EvDeparture(
                departure_utc=t_dep.isoformat().replace("+00:00", "Z"), soc_pct=float(soc),
                target_soc_pct=float(self.target_soc_pct), reachable=bool(reachable),
                shortfall_kwh=max(self.target_soc_pct - soc, 0.0) / 100.0 * ev.capacity_kwh))
            self.arrival = None
