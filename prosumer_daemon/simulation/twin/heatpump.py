"""Heat-pump physics of the twin: COP, supply temperature, PWM on/off schedules, DHW capacity.

* COP as a fraction η of the Carnot COP between condensing and evaporating temperature
  (e.g. VDI 4650 / Staffell et al. 2012 use the same form; η ≈ 0.4–0.5 for air-source units):
  COP = η·(T_w + ΔT_cond + 273.15)/max((T_w + ΔT_cond) − (T_src − ΔT_evap), lift_min), reduced
  by a defrost penalty for an ambient source inside the frosting band, clipped to
  [cop_min, cop_max].
* Space-heating supply temperature: the warmest open panel + ΔT (``panel``) or a linear heating
  curve in the ambient temperature (``heating_curve``).
* PWM: a requested mean thermal power φ_set over one PWM period becomes one pulse of
  round(d·n) sub-steps at the on-level φ_on (d = φ_set/φ_on clipped to [0, 1]); pulses shorter
  than the minimum on-time become the minimum on-time (if d·n ≥ half of it) or nothing, so the
  delivered mean is within max(½ sub-step, ½ min-on) · φ_on / period of the request.
"""

from __future__ import annotations

import math

import numpy as np

from prosumer_daemon.simulation.twin.params import (
    CopParams,
    DhwHeatPumpParams,
    HeatingCurve,
    SpaceHeatingTwinParams,
)

KELVIN = 273.15


def cop_carnot_fraction(p: CopParams, t_water_c: float | np.ndarray,
                        t_source_c: float | np.ndarray, ambient_source: bool = True
                        ) -> float | np.ndarray:
    """COP for water at ``t_water_c`` (condenser side) and a source at ``t_source_c`` [°C]."""
    t_cond = np.asarray(t_water_c, dtype=float) + p.condenser_approach_k
    t_evap = np.asarray(t_source_c, dtype=float) - p.evaporator_approach_k
    lift = np.maximum(t_cond - t_evap, p.min_lift_k)
    cop = p.carnot_efficiency * (t_cond + KELVIN) / lift
    if ambient_source and p.defrost_penalty_frac > 0:
        lo, hi = p.defrost_band_c
        frost = (np.asarray(t_source_c) >= lo) & (np.asarray(t_source_c) <= hi)
        cop = np.where(frost, cop * (1 - p.defrost_penalty_frac), cop)
    out = np.clip(cop, p.cop_min, p.cop_max)
    return float(out) if out.ndim == 0 else out


def heating_curve_c(c: HeatingCurve, t_amb_c: float) -> float:
    """Supply temperature [°C] of the heating curve at ambient ``t_amb_c``."""
    slope = (c.t_supply_design_c - c.t_supply_at_20c_c) / (20.0 - c.t_amb_design_c)
    t = c.t_supply_at_20c_c + slope * (20.0 - t_amb_c)
    return min(max(t, c.t_supply_min_c), c.t_supply_max_c)


def sh_supply_c(p: SpaceHeatingTwinParams, t_amb_c: float, t_slab_open_c: np.ndarray) -> float:
    """Supply temperature [°C] while the valves of the rooms with slabs at ``t_slab_open_c`` are
    open (non-empty)."""
    if p.supply_mode == "heating_curve":
        return heating_curve_c(p.heating_curve, t_amb_c)
    return float(np.max(t_slab_open_c)) + p.panel_delta_k


def pwm_on_steps(phi_set_kw: np.ndarray, phi_on_kw: np.ndarray, n_steps: int,
                 min_on_steps: int) -> np.ndarray:
    """Number of on sub-steps per actuator in a PWM period of ``n_steps`` sub-steps."""
    duty = np.clip(np.asarray(phi_set_kw, float) / phi_on_kw, 0.0, 1.0)
    exact = duty * n_steps
    on = np.floor(exact + 0.5).astype(int)
    short = (on > 0) & (on < min_on_steps)
    on = np.where(short, np.where(exact >= min_on_steps / 2, min_on_steps, 0), on)
    return np.minimum(on, n_steps)


def min_on_steps(min_on_min: float, dt_s: int) -> int:
    """Minimum on-time in sub-steps (at least one)."""
    return max(1, math.ceil(min_on_min * 60 / dt_s - 1e-9))


def dhw_thermal_kw(p: DhwHeatPumpParams, t_cond_water_c: float, t_source_c: float) -> float:
    """Thermal output [kW, ≥ 0] of the fixed-speed DHW heat pump (before actuation error)."""
    f = (1 + p.capacity_per_k_source * (t_source_c - p.t_source_ref_c)
         + p.capacity_per_k_cond * (t_cond_water_c - p.t_cond_ref_c))
    return max(p.phi_nominal_kw * f, 0.0)
