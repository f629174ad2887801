"""The digital twin: a minute-resolution plant simulator for closed-loop tests of controllers.

:class:`DigitalTwin` advances rooms (:mod:`.rooms`), the space-heating heat pump with PWM valves
(:mod:`.heatpump`), the stratified DHW tank (:mod:`.tank`), battery and EV (:mod:`.storage`), PV
(:mod:`.solar`) and the uncontrolled load on an internal step of ``dt_s`` seconds (≤ 60) from
15-min reference inputs. It is independent of the controller's models and parameters.

Inputs within a 15-min interval: GHI, PV, gains, ``p_fix_kw`` and the draw volume are interval
means and held (so energies match the data); ``t_amb_c`` is interpolated linearly between the
interval midpoints. A draw is tapped at ``tap_flow_l_per_min`` from the start of its interval
(spread evenly if it would not fit).

Randomness (sensor noise, actuation error, airing, day-to-day gains) comes from
``numpy.random.default_rng([seed, stream, key])`` with a time key, so it is reproducible and does
not depend on how often ``measure`` is called or on other streams being switched off.
"""

from __future__ import annotations

from collections.abc import Iterable
from datetime import UTC, datetime, timedelta
from typing import Protocol
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd

from prosumer_daemon.errors import InputError
from prosumer_daemon.simulation.twin import heatpump as hp
from prosumer_daemon.simulation.twin import solar
from prosumer_daemon.simulation.twin.params import InitialState, TwinParams
from prosumer_daemon.simulation.twin.records import (
    EnergyBalance,
    StepRecord,
    TwinCommand,
    TwinMeasurement,
    TwinState,
)
from prosumer_daemon.simulation.twin.rooms import RoomNetwork
from prosumer_daemon.simulation.twin.schedules import occupancy_fraction, window_openings
from prosumer_daemon.simulation.twin.storage import Storage
from prosumer_daemon.simulation.twin.tank import StratifiedTank, mix_inversions

# the inputs' step (the twin imports nothing of the controller, not even its time grid)
INPUT_STEP = timedelta(minutes=15)

REQUIRED_COLUMNS = ("t_amb_c", "ghi_w_per_m2", "p_fix_kw", "dhw_draw_l")
STREAM_SENSOR = 1
STREAM_ACTUATION = 2
STREAM_BIAS = 3
STREAM_METER = 4


class EvSessionLike(Protocol):
    """An EV connection window (e.g. ``reference_data.EvSession``)."""

    arrival_utc: datetime
    departure_utc: datetime
    trip_kwh: float


def _check_inputs(inputs: pd.DataFrame) -> pd.DataFrame:
    if not isinstance(inputs, pd.DataFrame):
        raise InputError("inputs must be a pandas DataFrame")
    missing = [c for c in REQUIRED_COLUMNS if c not in inputs.columns]
    if missing:
        raise InputError(f"inputs lack the columns {missing}")
    idx = inputs.index
    if not isinstance(idx, pd.DatetimeIndex) or idx.tz is None:
        raise InputError("inputs need a timezone-aware DatetimeIndex of 15-min interval starts")
    if len(idx) < 1:
        raise InputError("inputs are empty")
    ns = idx.tz_convert(UTC).tz_localize(None).to_numpy().astype("datetime64[ns]").astype(np.int64)
    if len(idx) > 1 and not (np.diff(ns) == 900 * 1_000_000_000).all():
        raise InputError("inputs must be on a regular 15-min grid without gaps")
    out = inputs[list(REQUIRED_COLUMNS)].astype(float).copy()
    out.index = idx.tz_convert(UTC)
    return out


class DigitalTwin:
    """The plant. ``measure()`` reads (noisy) sensors, ``step(command)`` advances the time.

    ``inputs``: 15-min reference inputs (``reference_data.load_inputs``) covering the simulated
    period; ``start_utc`` must be one of its interval starts. ``ev_sessions``: connection windows
    (``reference_data.load_ev_sessions``); a session's ``trip_kwh`` is taken from the car when it
    arrives after ``start_utc``. ``initial`` overrides ``params.initial``.
    """

    def __init__(self, params: TwinParams, start_utc: datetime, inputs: pd.DataFrame,
                 ev_sessions: Iterable[EvSessionLike] = (), seed: int = 0,
                 initial: InitialState | None = None):
        if start_utc.tzinfo is None:
            raise InputError("start_utc must be timezone-aware (UTC)")
        if not (1 <= params.dt_s <= 60 and 60 % params.dt_s == 0):
            raise InputError(f"dt_s must divide 60 (got {params.dt_s})")
        if (params.pwm_period_min * 60) % params.dt_s or 15 % params.pwm_period_min:
            raise InputError("pwm_period_min must divide 15 and be a multiple of dt_s")
        self.params = params
        self.seed = int(seed)
        self._tz = ZoneInfo(params.timezone)
        df = _check_inputs(inputs)
        start = pd.Timestamp(start_utc).tz_convert(UTC)
        pos = df.index.searchsorted(start)
        if pos >= len(df) or df.index[pos] != start:
            raise InputError(f"start {start.isoformat()} is not an interval start of the inputs")
        self._dt_h = params.dt_s / 3600.0
        self._dt_ns = params.dt_s * 1_000_000_000
        self._subs = 900 // params.dt_s
        self._t0_ns = int(df.index[0].value)
        self._n_int = len(df)
        self._k0 = self._k = pos * self._subs
        self._names = params.room_names
        self._prepare_inputs(df)
        self._prepare_ev(ev_sessions)
        end = df.index[-1] + INPUT_STEP
        self._windows = window_openings(params.window_events, params.airing, self._names,
                                        self._tz, self.seed, df.index[0].to_pydatetime(),
                                        end.to_pydatetime())
        self._init_plant(initial or params.initial)
        bias = np.random.default_rng([self.seed, STREAM_BIAS]).standard_normal(len(self._names) + 1)
        self._bias_sh = params.space_heating.actuation.bias_std * bias[:-1]
        self._bias_dhw = params.dhw.heat_pump.actuation.bias_std * float(bias[-1])
        prev = pos - 1
        self._last = (
            (-float(self._pv_avail[prev]), float(self._p_fix[prev]), float(self._draw[prev]))
            if prev >= 0 else (float("nan"),) * 3)

    # ------------------------------------------------------------------ set-up
    def _prepare_inputs(self, df: pd.DataFrame) -> None:
        p = self.params
        self._t_amb_int = df["t_amb_c"].to_numpy(float)
        self._p_fix = df["p_fix_kw"].to_numpy(float)
        self._draw = df["dhw_draw_l"].to_numpy(float)
        ghi = df["ghi_w_per_m2"].to_numpy(float)
        self._bad_int = ~(np.isfinite(self._t_amb_int) & np.isfinite(self._p_fix)
                          & np.isfinite(self._draw) & np.isfinite(ghi))
        mid = (df.index + INPUT_STEP / 2).tz_convert(None).to_numpy()
        t_amb = np.nan_to_num(self._t_amb_int)
        comp = solar.irradiance_components(mid, np.nan_to_num(ghi), p.pv.latitude_deg,
                                           p.pv.longitude_deg)
        self._pv_avail = solar.pv_ac_kw(p.pv, comp, t_amb)
        occ = occupancy_fraction(df.index, p.occupancy, self._tz, self.seed)
        n, r = len(df), len(p.rooms)
        g_air, g_slab = np.zeros((n, r)), np.zeros((n, r))
        for j, room in enumerate(p.rooms):
            sol = np.zeros(n)
            for g in room.glazing:
                irr = (comp["ghi"] if g.azimuth_deg is None else
                       solar.plane_irradiance_w_per_m2(comp, 90.0, g.azimuth_deg, p.pv.albedo))
                sol += g.aperture_m2 * irr / 1000.0
            internal = room.internal_gain_peak_kw * occ
            g_air[:, j] = sol * (1 - room.solar_to_slab_frac) + internal * (
                1 - room.internal_to_slab_frac)
            g_slab[:, j] = sol * room.solar_to_slab_frac + internal * room.internal_to_slab_frac
        self._gain_air, self._gain_slab = g_air, g_slab
        # ambient at sub-step midpoints, linear between interval midpoints
        subs = self._subs
        t_sub = (np.arange(n * subs) + 0.5) / subs  # in intervals since the first start
        self._t_amb_sub = np.interp(t_sub, np.arange(n) + 0.5, t_amb)

    def _prepare_ev(self, sessions: Iterable[EvSessionLike]) -> None:
        total = self._n_int * self._subs
        self._ev_conn = np.zeros(total + 1, dtype=bool)
        self._ev_trip = np.zeros(total + 1)
        self._ev_depart = np.zeros(total + 1, dtype=bool)
        for s in sessions:
            a = self._substep_at(s.arrival_utc)
            d = self._substep_at(s.departure_utc)
            a_c, d_c = max(a, 0), min(d, total)
            if d_c <= a_c:
                continue
            self._ev_conn[a_c:d_c] = True
            if a >= 0:
                self._ev_trip[a] += float(s.trip_kwh)
            if d <= total:
                self._ev_depart[d] = True

    def _substep_at(self, t: datetime) -> int:
        """Index of the first sub-step starting at or after ``t``."""
        ns = int(pd.Timestamp(t).value) - self._t0_ns
        return -((-ns) // self._dt_ns)

    def _init_plant(self, init: InitialState) -> None:
        p = self.params
        missing = [n for n in self._names if n not in init.t_room_c]
        if missing:
            raise InputError(f"initial state lacks t_room_c for rooms {missing}")
        t_air = np.array([init.t_room_c[n] for n in self._names], float)
        slab = init.t_slab_c or {}
        t_slab = np.array([slab.get(n, init.t_room_c[n]) for n in self._names], float)
        self._rooms = RoomNetwork(p.rooms, p.adjacency, self._dt_h, t_air, t_slab, p.t_boundary_c)
        layers = (np.full(p.dhw.layers, float(init.t_dhw_c))
                  if isinstance(init.t_dhw_c, int | float) else np.asarray(init.t_dhw_c, float))
        if layers.shape != (p.dhw.layers,):
            raise InputError(f"initial t_dhw_c needs 1 or {p.dhw.layers} values")
        self._tank = StratifiedTank(p.dhw, mix_inversions(layers))
        self._bat = Storage(p.battery, init.soc_bat_pct)
        self._p_bat_prev = 0.0  # the battery's power in the last sub-step (grid-target loop)
        self._meter_bias = p.grid_target.meter_bias_rel * float(
            np.random.default_rng([self.seed, STREAM_METER]).standard_normal())
        self._ev = Storage(p.ev, init.soc_ev_pct)
        self._phi_on = np.array([r.phi_on_kw for r in p.rooms])
        self._dhw_locked = self._tank.t_condenser_c >= p.dhw.heat_pump.t_cutout_c

    # ------------------------------------------------------------------ queries
    @property
    def t_utc(self) -> datetime:
        """Current twin time (aware UTC)."""
        return self._time(self._k)

    def _time(self, k: int) -> datetime:
        return pd.Timestamp(self._t0_ns + k * self._dt_ns, tz=UTC).to_pydatetime()

    def _connected(self, k: int) -> bool:
        return bool(self._ev_conn[k]) if k < len(self._ev_conn) else False

    def pv_available_kw(self, start_utc: datetime, n: int) -> np.ndarray:
        """Uncurtailed PV AC power [kW, ≥ 0: a magnitude, the paper's P_pv is its negative] of
        the ``n`` 15-min input intervals from ``start_utc`` (the truth, e.g. for a perfect
        forecast or to back-fill a historian); any intervals of the inputs, also before the
        start."""
        ns = int(pd.Timestamp(start_utc).value) - self._t0_ns
        i, rest = divmod(ns, 900 * 1_000_000_000)
        if rest or i < 0 or n < 0 or i + n > self._n_int:
            raise InputError(f"{n} PV intervals from {start_utc} are not on the inputs' grid")
        return self._pv_avail[i:i + n].copy()

    def state(self) -> TwinState:
        """The true full state now."""
        rooms = self._rooms
        return TwinState(
            t_utc=self.t_utc,
            t_air_c=dict(zip(self._names, rooms.t_air_c.tolist(), strict=True)),
            t_slab_c=dict(zip(self._names, rooms.t_slab_c.tolist(), strict=True)),
            t_dhw_layers_c=tuple(self._tank.t_c.tolist()),
            e_bat_kwh=self._bat.e_kwh, e_ev_kwh=self._ev.e_kwh,
            soc_bat_pct=self._bat.soc_pct, soc_ev_pct=self._ev.soc_pct,
            ev_connected=self._connected(self._k),
        )

    def measure(self) -> TwinMeasurement:
        """Sensor readings now (noisy, seeded by the time) with the noise-free ``.truth``."""
        t = self.t_utc
        p_pv, p_fix, draw = self._last
        truth = TwinMeasurement(
            t_utc=t,
            t_room_c=dict(zip(self._names, self._rooms.t_air_c.tolist(), strict=True)),
            t_dhw_avg_c=self._tank.t_avg_c, t_dhw_top_c=self._tank.t_top_c,
            soc_bat_pct=self._bat.soc_pct, soc_ev_pct=self._ev.soc_pct,
            ev_connected=self._connected(self._k), p_pv_kw=p_pv, p_fix_kw=p_fix,
            dhw_draw_l=draw)
        s = self.params.sensors
        z = np.random.default_rng([self.seed, STREAM_SENSOR, int(t.timestamp())]).standard_normal(
            len(self._names) + 7)
        r = len(self._names)
        rooms = {n: v + s.t_room_c * float(z[i]) for i, (n, v) in enumerate(truth.t_room_c.items())}

        def soc(v: float, zi: float) -> float:
            return min(max(v + s.soc_pct * zi, 0.0), 100.0)

        return TwinMeasurement(
            t_utc=t, t_room_c=rooms,
            t_dhw_avg_c=truth.t_dhw_avg_c + s.t_dhw_c * float(z[r]),
            t_dhw_top_c=truth.t_dhw_top_c + s.t_dhw_c * float(z[r + 1]),
            soc_bat_pct=soc(truth.soc_bat_pct, float(z[r + 2])),
            soc_ev_pct=soc(truth.soc_ev_pct, float(z[r + 3])),
            ev_connected=truth.ev_connected,
            p_pv_kw=min(p_pv * (1 + s.p_rel * float(z[r + 4])), 0.0),
            p_fix_kw=max(p_fix * (1 + s.p_rel * float(z[r + 5])), 0.0),
            dhw_draw_l=max(draw * (1 + s.dhw_draw_rel * float(z[r + 6])), 0.0),
            truth=truth)

    # ------------------------------------------------------------------ stepping
    def _phi_set(self, command: TwinCommand) -> np.ndarray:
        unknown = set(command.phi_sh_kw) - set(self._names)
        if unknown:
            raise InputError(f"phi_sh_kw names unknown rooms {sorted(unknown)}")
        phi = np.array([float(command.phi_sh_kw.get(n, 0.0)) for n in self._names])
        values = [*phi.tolist(), command.p_bat_kw, command.p_ev_kw]
        if command.p_pv_limit_kw is not None:
            values.append(command.p_pv_limit_kw)
            if command.p_pv_limit_kw < 0:
                raise InputError("p_pv_limit_kw must be ≥ 0 (a magnitude) or None")
        if not np.all(np.isfinite(values)):
            raise InputError("command contains a non-finite value")
        return np.maximum(phi, 0.0)

    def step(self, command: TwinCommand, duration_min: int = 15) -> StepRecord:
        """Hold ``command`` for ``duration_min`` minutes (a multiple of the PWM period)."""
        p = self.params
        n_period = p.pwm_period_min * 60 // p.dt_s
        n = int(duration_min * 60) // p.dt_s
        if n <= 0 or n % n_period or duration_min * 60 % p.dt_s:
            raise InputError(f"duration_min must be a positive multiple of the PWM period "
                             f"({p.pwm_period_min} min), got {duration_min}")
        k_start = self._k
        first, last = k_start // self._subs, (k_start + n - 1) // self._subs
        if last >= self._n_int:
            raise InputError(f"the inputs end before {self._time(k_start + n).isoformat()}")
        if self._bad_int[first:last + 1].any():
            bad = first + int(np.flatnonzero(self._bad_int[first:last + 1])[0])
            raise InputError(f"inputs have a missing value in the interval starting "
                             f"{self._time(bad * self._subs).isoformat()}")
        phi_set = self._phi_set(command)
        acc = _Accumulator(len(self._names), n)
        self._rooms.reset_balance()
        self._tank.reset_balance()
        for _ in range(n // n_period):
            self._run_period(command, phi_set, n_period, acc)
        return self._record(k_start, acc)

    def _run_period(self, cmd: TwinCommand, phi_set: np.ndarray, n_period: int,
                    acc: _Accumulator) -> None:
        """One PWM period of sub-steps."""
        p = self.params
        sh, dhw_hp = p.space_heating, p.dhw.heat_pump
        dt_h, subs, k_p = self._dt_h, self._subs, self._k
        noise = np.random.default_rng(
            [self.seed, STREAM_ACTUATION, int(self._time(k_p).timestamp())]
        ).standard_normal(len(self._names) + 1)
        err_sh = np.maximum(1 + self._bias_sh + sh.actuation.noise_std * noise[:-1], 0.0)
        err_dhw = max(1 + self._bias_dhw + dhw_hp.actuation.noise_std * float(noise[-1]), 0.0)
        on_steps = hp.pwm_on_steps(phi_set, self._phi_on, n_period,
                                   hp.min_on_steps(sh.min_on_min, p.dt_s))
        level = self._phi_on * err_sh
        t_ns = self._t0_ns + (k_p + np.arange(n_period)) * self._dt_ns
        extra = self._windows.extra_ua(t_ns, len(self._names))
        if extra is not None:
            acc.window_open += (extra > 0).sum(axis=0)
        ambient_src = dhw_hp.source == "ambient"
        limit = np.inf if cmd.p_pv_limit_kw is None else cmd.p_pv_limit_kw
        rooms, tank = self._rooms, self._tank
        for s in range(n_period):
            k = k_p + s
            i = k // subs
            t_amb = float(self._t_amb_sub[k])
            # space heating: PWM valves into the slabs
            is_open = s < on_steps
            phi = np.where(is_open, level, 0.0)
            total = float(phi.sum())
            p_sh = 0.0
            if total > 0:
                if total > sh.phi_max_kw:
                    phi *= sh.phi_max_kw / total
                    total = sh.phi_max_kw
                t_sup = hp.sh_supply_c(sh, t_amb, rooms.t_slab_c[is_open])
                p_sh = total / hp.cop_carnot_fraction(sh.cop, t_sup, t_amb) + sh.p_aux_kw
            rooms.advance(self._gain_air[i], self._gain_slab[i], phi,
                          t_amb, None if extra is None else extra[s])
            # hot water: draw, heat pump, losses
            v_mix = self._draw_in_substep(i, k - i * subs)
            phi_dhw = p_dhw = 0.0
            t_w = tank.t_condenser_c
            if t_w >= dhw_hp.t_cutout_c:
                self._dhw_locked = True
            elif t_w < dhw_hp.t_cutout_c - dhw_hp.cutout_hysteresis_k:
                self._dhw_locked = False
            if cmd.dhw_on:
                acc.dhw_cutout |= self._dhw_locked
                if not self._dhw_locked:
                    t_src = t_amb if ambient_src else p.dhw.t_plant_room_c
                    phi_dhw = hp.dhw_thermal_kw(dhw_hp, t_w, t_src) * err_dhw
                    p_dhw = phi_dhw / hp.cop_carnot_fraction(dhw_hp.cop, t_w, t_src,
                                                             ambient_source=ambient_src)
            tank.advance(dt_h, v_mix, phi_dhw)
            # electrical storage (the battery last: in grid-target mode it balances the rest)
            if self._ev_depart[k]:
                acc.departures.append((self._time(k), self._ev.soc_pct))
            if self._ev_trip[k] > 0 and k > self._k0:
                acc.trip += float(self._ev_trip[k])
                acc.trip_short += self._ev.take_kwh(float(self._ev_trip[k]))
            if self._ev_conn[k]:
                p_ev = self._ev.advance(cmd.p_ev_kw, dt_h)
                acc.ev_steps += 1
            else:
                p_ev = self._ev.advance(0.0, dt_h)
            p_avail = float(self._pv_avail[i])
            p_pv = -min(p_avail, limit)
            p_fix = float(self._p_fix[i])
            if cmd.p_flex_target_kw is not None:  # the grid-target loop, meter and dynamics
                p_bat = self._bat.advance(self._grid_target_power(
                    cmd.p_flex_target_kw, p_sh + p_dhw + p_ev + p_pv, k), dt_h)
            elif cmd.battery_self_consumption:  # on the metered rest, never from the grid
                p_bat = self._bat.advance(-(p_sh + p_dhw + p_ev + p_pv + p_fix), dt_h)
            elif cmd.p_import_cap_kw is not None or cmd.p_export_cap_kw is not None:
                p_bat = self._bat.advance(self._grid_limit_power(
                    cmd, p_sh + p_dhw + p_ev + p_pv + p_fix, k), dt_h)
            else:
                p_bat = self._bat.advance(cmd.p_bat_kw, dt_h)
            self._p_bat_prev = p_bat
            net = p_sh + p_dhw + p_bat + p_ev + p_pv + p_fix
            acc.add(phi, p_sh, phi_dhw, p_dhw, p_bat, p_ev, p_pv, p_avail, p_fix, net, t_amb,
                    v_mix)
        self._k += n_period

    def _grid_target_power(self, target_kw: float, others_kw: float, k: int) -> float:
        """The battery's mean power over one sub-step in grid-target mode (``GridTargetParams``).

        The loop makes the *metered* flexible sum meet the target: with a meter error e the
        battery settles at target/(1 + e) − others. It starts from the previous sub-step's power,
        acts ``meter_delay_s`` late, approaches with ``response_tau_s`` and at most
        ``ramp_kw_per_s``; the mean over the sub-step keeps the part of the change it missed."""
        g = self.params.grid_target
        dt = float(self.params.dt_s)
        z = np.random.default_rng([self.seed, STREAM_METER, k]).standard_normal()
        e = self._meter_bias + g.meter_noise_rel * float(z) / np.sqrt(max(dt, 1.0))
        ideal = target_kw / (1.0 + e) - others_kw
        prev = self._p_bat_prev
        change = ideal - prev
        ramp_s = abs(change) / g.ramp_kw_per_s
        late_s = g.meter_delay_s + g.response_tau_s + 0.5 * ramp_s
        missed = min(late_s / dt, 1.0)  # share of the change missing from the sub-step's mean
        return ideal - missed * change

    def _grid_limit_power(self, cmd: TwinCommand, rest_kw: float, k: int) -> float:
        """The battery's power in grid-limit mode: ``p_bat_kw`` unless the grid import (export)
        with it would pass the cap; then the grid-target loop on the grid meter, with the cap
        as its target (same meter error, delay and ramp)."""
        p = cmd.p_bat_kw
        if cmd.p_import_cap_kw is not None and p + rest_kw > cmd.p_import_cap_kw:
            return min(p, self._grid_target_power(cmd.p_import_cap_kw, rest_kw, k))
        if cmd.p_export_cap_kw is not None and p + rest_kw < -cmd.p_export_cap_kw:
            return max(p, self._grid_target_power(-cmd.p_export_cap_kw, rest_kw, k))
        return p

    def _draw_in_substep(self, i: int, s: int) -> float:
        """Mixed tap water [L] drawn in sub-step ``s`` of interval ``i``."""
        v = float(self._draw[i])
        if v <= 0:
            return 0.0
        subs = self._subs
        per_step = self.params.dhw.tap_flow_l_per_min * self.params.dt_s / 60.0
        if v >= per_step * subs:
            return v / subs
        return min(max(v - s * per_step, 0.0), per_step)

    def _record(self, k_start: int, acc: _Accumulator) -> StepRecord:
        n = acc.n
        names = self._names
        rb = self._rooms.balance()
        rooms = {
            name: EnergyBalance(float(rb.heat_in_kwh[j]), float(rb.gains_kwh[j]),
                                float(rb.loss_kwh[j]), float(rb.exchange_out_kwh[j]), 0.0,
                                float(rb.stored_delta_kwh[j]))
            for j, name in enumerate(names)}
        network = EnergyBalance(
            float(rb.heat_in_kwh.sum()), float(rb.gains_kwh.sum()), float(rb.loss_kwh.sum()),
            float(rb.exchange_out_kwh.sum()), 0.0, float(rb.stored_delta_kwh.sum()))
        tb = self._tank.balance()
        tank = EnergyBalance(tb["heat_in_kwh"], 0.0, tb["loss_kwh"], 0.0, tb["drawn_kwh"],
                             tb["stored_delta_kwh"])
        phi_sh = acc.phi_sh / n
        p_sh, phi_dhw, p_dhw = acc.p_sh / n, acc.phi_dhw / n, acc.p_dhw / n
        p_pv, p_fix = acc.p_pv / n, acc.p_fix / n
        draw = acc.v_mix
        self._last = (p_pv, p_fix, draw)
        t_air, t_slab = self._rooms.t_air_c, self._rooms.t_slab_c
        return StepRecord(
            t_start_utc=self._time(k_start), t_end_utc=self.t_utc,
            p_sh_kw=p_sh, phi_sh_kw=dict(zip(names, phi_sh.tolist(), strict=True)),
            p_dhw_kw=p_dhw, phi_dhw_kw=phi_dhw, p_bat_kw=acc.p_bat / n, p_ev_kw=acc.p_ev / n,
            p_pv_kw=p_pv, p_pv_available_kw=-acc.p_avail / n, p_fix_kw=p_fix,
            p_net_kw=acc.net / n, p_gtb_kw=acc.gtb / n, p_btg_kw=acc.btg / n,
            cop_sh=float(phi_sh.sum() / p_sh) if p_sh > 0 else None,
            cop_dhw=phi_dhw / p_dhw if p_dhw > 0 else None,
            t_amb_c=acc.t_amb / n, dhw_draw_l=draw, dhw_hot_l=tb["v_hot_l"],
            dhw_tap_shortfall_kwh=tb["tap_shortfall_kwh"], dhw_cutout=acc.dhw_cutout,
            ev_connected=self._connected(self._k), ev_connected_frac=acc.ev_steps / n,
            ev_trip_kwh=acc.trip, ev_trip_shortfall_kwh=acc.trip_short,
            ev_departures=tuple(acc.departures),
            window_open_frac=dict(zip(names, (acc.window_open / n).tolist(), strict=True)),
            t_room_c=dict(zip(names, t_air.tolist(), strict=True)),
            t_slab_c=dict(zip(names, t_slab.tolist(), strict=True)),
            t_dhw_avg_c=self._tank.t_avg_c, t_dhw_top_c=self._tank.t_top_c,
            t_dhw_layers_c=tuple(self._tank.t_c.tolist()),
            soc_bat_pct=self._bat.soc_pct, soc_ev_pct=self._ev.soc_pct,
            rooms=rooms, room_network=network, tank=tank)


class _Accumulator:
    """Sums over the sub-steps of one ``step`` call."""

    def __init__(self, n_rooms: int, n: int):
        self.n = n
        self.phi_sh = np.zeros(n_rooms)
        self.window_open = np.zeros(n_rooms)
        self.p_sh = self.phi_dhw = self.p_dhw = self.p_bat = self.p_ev = 0.0
        self.p_pv = self.p_avail = self.p_fix = self.net = self.gtb = self.btg = 0.0
        self.t_amb = self.v_mix = self.trip = self.trip_short = 0.0
        self.ev_steps = 0
        self.dhw_cutout = False
        self.departures: list[tuple[datetime, float]] = []

    def add(self, phi: np.ndarray, p_sh: float, phi_dhw: float, p_dhw: float, p_bat: float,
            p_ev: float, p_pv: float, p_avail: float, p_fix: float, net: float, t_amb: float,
            v_mix: float) -> None:
        self.phi_sh += phi
        self.p_sh += p_sh
        self.phi_dhw += phi_dhw
        self.p_dhw += p_dhw
        self.p_bat += p_bat
        self.p_ev += p_ev
        self.p_pv += p_pv
        self.p_avail += p_avail
        self.p_fix += p_fix
        self.net += net
        if net > 0:
            self.gtb += net
        else:
            self.btg += net
        self.t_amb += t_amb
        self.v_mix += v_mix
