"""Stratified hot-water tank: N equal layers (0 = bottom), one explicit sub-step at a time.

Operator splitting per sub-step, each part exactly energy-conserving with its own bookkeeping:

1. **draw** — the tap mixes hot water from the top layer with cold mains water to ``t_tap_c``
   (thermostatic mixing valve): the hot volume is V_mix·(T_tap − T_cold)/(T_top − T_cold) (all of
   V_mix if the top is not hotter than the tap, and the shortfall is booked). The same volume of
   cold water enters at the bottom and the column moves up (first-order upwind / donor-cell
   advection, split into moves of at most one layer volume). Heat drawn = ρc·V_hot·(T_top − T_cold).
2. **heat pump** — the condenser (an immersed coil over the condenser layers, condensing at one
   temperature, with a UA large against the power) heats the coldest water around it first: the
   energy of the sub-step raises the coldest condenser layers to a common level ("water
   filling"); buoyancy (4.) then carries heated water upwards.
3. **losses and conduction** — UA to the plant room per layer (jacket area share, the end caps on
   the bottom and top layers) and effective vertical conduction between neighbours (water + wall).
4. **buoyancy** — any inversion (a layer warmer than the one above) is mixed away by pooling
   adjacent violators into their volume-weighted mean (the standard fully-mixed-inversion rule of
   multi-node tank models, e.g. TRNSYS Type 4/60), which conserves energy exactly.

Energies in kWh, temperatures in °C, volumes in litres; stored energy is Σ C_layer·T_layer.
"""

from __future__ import annotations

import math

import numpy as np

from prosumer_daemon.simulation.twin.params import TankTwinParams


def mix_inversions(t: np.ndarray) -> np.ndarray:
    """Equal-volume layers (bottom first) with inversions fully mixed: the closest
    non-decreasing profile with the same energy (pool-adjacent-violators)."""
    if np.all(t[1:] >= t[:-1]):
        return t
    vals: list[float] = []
    counts: list[int] = []
    for v in t.tolist():
        vals.append(v)
        counts.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            v2, c2 = vals.pop(), counts.pop()
            v1, c1 = vals.pop(), counts.pop()
            vals.append((v1 * c1 + v2 * c2) / (c1 + c2))
            counts.append(c1 + c2)
    return np.repeat(np.array(vals), counts)


def fill_coldest(t: np.ndarray, e_k: float) -> np.ndarray:
    """Add ``e_k`` layer-kelvins (energy / layer capacity) to equal-volume layers, raising the
    coldest ones to a common level first ("water filling"); returns the new temperatures."""
    order = np.argsort(t, kind="stable")
    s = t[order]
    n = len(s)
    level = (e_k + s.sum()) / n
    for m in range(1, n):
        need = m * s[m] - s[:m].sum()  # to bring the m coldest up to the next one
        if e_k <= need:
            level = (e_k + s[:m].sum()) / m
            break
    out = t.copy()
    out[order] = np.maximum(s, level)
    return out


class StratifiedTank:
    """Layer temperatures ``t_c`` (bottom first) and the energy bookkeeping since the last reset."""

    def __init__(self, p: TankTwinParams, t_layers_c: np.ndarray):
        self.p = p
        n = p.layers
        self.t_c = np.asarray(t_layers_c, dtype=float).copy()
        if self.t_c.shape != (n,):
            raise ValueError(f"tank needs {n} layer temperatures, got {self.t_c.shape}")
        self.v_layer_l = p.volume_l / n
        self.c_layer_kwh_per_k = p.rho_cp_kj_per_l_k * self.v_layer_l / 3600.0
        v_m3 = p.volume_l / 1000.0
        d = (4 * v_m3 / (math.pi * p.height_to_diameter)) ** (1 / 3)
        h = p.height_to_diameter * d
        a_cap, a_side = math.pi * d * d / 4, math.pi * d * h
        area = np.full(n, a_side / n)
        area[0] += a_cap
        area[-1] += a_cap
        self.ua_layer_kw_per_k = p.ua_kw_per_k * area / area.sum()
        self.ua_vertical_kw_per_k = p.k_eff_w_per_m_k * a_cap / (h / n) / 1000.0
        lo, hi = p.heat_pump.condenser_layers
        self.cond = slice(lo, hi + 1)
        self.n_cond = hi + 1 - lo
        self.top_sensor = n - 1 if p.top_sensor_layer is None else p.top_sensor_layer
        self.reset_balance()

    # ---------------------------------------------------------------- state
    @property
    def t_avg_c(self) -> float:
        return float(self.t_c.mean())

    @property
    def t_top_c(self) -> float:
        return float(self.t_c[self.top_sensor])

    @property
    def t_condenser_c(self) -> float:
        """Coldest condenser layer [°C]: the water the coil heats, which sets the condensing
        temperature (+ approach) and is what the high-limit thermostat reads."""
        return float(self.t_c[self.cond].min())

    @property
    def stored_kwh(self) -> float:
        """Σ C·T relative to 0 °C [kWh]."""
        return float(self.c_layer_kwh_per_k * self.t_c.sum())

    # ---------------------------------------------------------------- one sub-step
    def advance(self, dt_h: float, v_mix_l: float, phi_hp_kw: float) -> None:
        """Draw ``v_mix_l`` litres of tap water, add ``phi_hp_kw`` for ``dt_h`` hours, lose heat."""
        p = self.p
        if v_mix_l > 0:
            self._draw(v_mix_l)
        t = self.t_c
        if phi_hp_kw > 0:
            t[self.cond] = fill_coldest(t[self.cond], phi_hp_kw * dt_h / self.c_layer_kwh_per_k)
            self._heat_in += phi_hp_kw * dt_h
        loss = self.ua_layer_kw_per_k * (t - p.t_plant_room_c) * dt_h
        flow_up = self.ua_vertical_kw_per_k * (t[:-1] - t[1:]) * dt_h  # layer j → j+1
        dq = -loss
        dq[:-1] -= flow_up
        dq[1:] += flow_up
        t += dq / self.c_layer_kwh_per_k
        self._loss += float(loss.sum())
        self.t_c = mix_inversions(t)

    def _draw(self, v_mix_l: float) -> None:
        p = self.p
        t_top = float(self.t_c[-1])
        if t_top > p.t_tap_c:
            v_hot = v_mix_l * (p.t_tap_c - p.t_cold_c) / (t_top - p.t_cold_c)
        else:
            v_hot = v_mix_l
            self._shortfall += p.rho_cp_kj_per_l_k * v_mix_l * (p.t_tap_c - t_top) / 3600.0
        n_moves = max(1, math.ceil(v_hot / self.v_layer_l - 1e-12))
        frac = v_hot / self.v_layer_l / n_moves
        t = self.t_c
        for _ in range(n_moves):
            self._drawn += frac * self.c_layer_kwh_per_k * (t[-1] - p.t_cold_c)
            below = np.concatenate(([p.t_cold_c], t[:-1]))
            t = t + frac * (below - t)
        self.t_c = t
        self._v_hot += v_hot
        self._v_mix += v_mix_l

    # ---------------------------------------------------------------- bookkeeping
    def reset_balance(self) -> None:
        self._e0 = self.stored_kwh
        self._heat_in = 0.0
        self._loss = 0.0
        self._drawn = 0.0
        self._shortfall = 0.0
        self._v_hot = 0.0
        self._v_mix = 0.0

    def balance(self) -> dict[str, float]:
        """Since the last reset [kWh, L]: heat_in, loss, drawn, stored_delta, shortfall, volumes."""
        return {
            "heat_in_kwh": self._heat_in,
            "loss_kwh": self._loss,
            "drawn_kwh": self._drawn,
            "stored_delta_kwh": self.stored_kwh - self._e0,
            "tap_shortfall_kwh": self._shortfall,
            "v_hot_l": self._v_hot,
            "v_mix_l": self._v_mix,
        }
