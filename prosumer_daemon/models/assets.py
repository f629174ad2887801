"""The paper's asset models (eqn:sh_model … eqn:net_exchange_min) as pure functions.

Every model is a scalar affine discrete-time system on the base step (``model_dt_min``):
x[k+1] = a·x[k] + Σ b_j·u_j[k] + d[k], where d collects the known disturbances (weather, draws,
constant offsets). ``resample`` turns it into the exact model of a step of m base steps with the
inputs held constant (A = a^m, B = Σ_{i<m} a^i·b) and the disturbances taken as they are on the base
grid (w = Σ_i a^{m-1-i}·d_i), so one 60-min step equals four 15-min steps.

Units: kW, kWh, °C, %, h, W/m², litres; signs as the paper (consumption > 0, discharge and PV < 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prosumer_daemon.domain.params import (
    BatteryParams,
    DhwParams,
    PvParams,
    RoomParams,
)
from prosumer_daemon.domain.timegrid import TimeGrid

# --- exact resampling -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ResampledScalar:
    """Per grid step k: x[k+1] = a[k]·x[k] + gain[k]·(Σ_j b_j·u_j[k]) + w[k]."""

    a: np.ndarray
    gain: np.ndarray
    w: np.ndarray


def resample(a: float, d_base: np.ndarray, grid: TimeGrid) -> ResampledScalar:
    """Exact resampling of x⁺ = a·x + b·u + d_i onto ``grid`` (u held over each grid step).

    ``gain[k] = Σ_{i<m} a^i`` multiplies the base-step input coefficient b;
    ``w[k] = Σ_{i<m} a^{m-1-i}·d_i`` over the base steps of grid step k.
    """
    d = np.asarray(d_base, dtype=float)
    if len(d) < grid.n_base:
        raise ValueError(f"disturbance has {len(d)} base steps, grid needs {grid.n_base}")
    m = grid.substeps
    off = grid.base_offsets
    a_k = a ** m.astype(float)
    gain = np.array([sum(a**i for i in range(mk)) for mk in m])
    w = np.empty(grid.n)
    for k in range(grid.n):
        seg = d[off[k]: off[k + 1]]
        powers = a ** np.arange(len(seg) - 1, -1, -1, dtype=float)
        w[k] = float(powers @ seg)
    return ResampledScalar(a=a_k, gain=gain, w=w)


# --- space heating (eqn:sh_model, eqn:sh_cop) ------------------------------------------------


def room_disturbance_k(room: RoomParams, t_amb_c: np.ndarray,
                       ghi_w_per_m2: np.ndarray) -> np.ndarray:
    """Per base step: e_amb·T_amb + e_irr·G + c (K)."""
    return (room.e_amb * np.asarray(t_amb_c, float)
            + room.e_irr_k_per_w_m2 * np.asarray(ghi_w_per_m2, float) + room.c_k)


def room_step(room: RoomParams, t_room_c: float, phi_sh_kw: float, t_amb_c: float,
              ghi_w_per_m2: float) -> float:
    """eqn:sh_model over one base step: the room temperature after it (°C)."""
    return (room.a * t_room_c + room.b_k_per_kw * phi_sh_kw
            + float(room_disturbance_k(room, np.array([t_amb_c]), np.array([ghi_w_per_m2]))[0]))


def sh_electric_kw(phi_sh_kw: np.ndarray | float, cop: float) -> np.ndarray | float:
    """eqn:sh_cop: electrical power of the SH heat pump for the summed thermal power (kW)."""
    return np.asarray(phi_sh_kw) / cop if np.ndim(phi_sh_kw) else float(phi_sh_kw) / cop


# --- domestic hot water (eqn:dhw_model, eqn:dhw_cop, eqn:power_up_low_constr_DHW) -------------


def dhw_disturbance_k(dhw: DhwParams, draw_l: np.ndarray, t_amb_c: np.ndarray | None = None
                      ) -> np.ndarray:
    """Per base step: e·m_draw + e_amb·T_amb + c (K)."""
    draw = np.asarray(draw_l, float)
    amb = np.zeros_like(draw) if t_amb_c is None else np.asarray(t_amb_c, float)
    return dhw.e_k_per_l * draw + dhw.e_amb * amb + dhw.c_k


def tank_step(dhw: DhwParams, t_dhw_c: float, on: float, draw_l: float, t_amb_c: float = 0.0
              ) -> float:
    """eqn:dhw_model over one base step with the heat pump on (1) or off (0)."""
    phi = dhw.cop * dhw.p_max_kw * on
    return (dhw.a * t_dhw_c + dhw.b_k_per_kw * phi
            + float(dhw_disturbance_k(dhw, np.array([draw_l]), np.array([t_amb_c]))[0]))


# --- battery and EV (eqn:ebat_model, eqn:ev_model) -------------------------------------------


@dataclass(frozen=True)
class StorageCoefficients:
    """SOC[k+1] = a·SOC[k] + b_ch·P_ch + b_ds·P_ds (+ drive) on one base step; % and kW."""

    a: float
    b_ch_pct_per_kw: float
    b_ds_pct_per_kw: float


def storage_coefficients(p: BatteryParams, dt_h: float) -> StorageCoefficients:
    """Base-step coefficients: self-loss, charge efficiency η_ch, discharge 1/η_ds (P_ds ≤ 0)."""
    return StorageCoefficients(
        a=1.0 - p.self_loss_pct_per_h / 100.0 * dt_h,
        b_ch_pct_per_kw=100.0 * p.eta_ch * dt_h / p.capacity_kwh,
        b_ds_pct_per_kw=100.0 * dt_h / (p.eta_ds * p.capacity_kwh),
    )


def soc_step(p: BatteryParams, dt_h: float, soc_pct: float, p_ch_kw: float, p_ds_kw: float,
             drive_kwh: float = 0.0) -> float:
    """One base step of the storage model; ``drive_kwh`` is energy taken by driving (EV)."""
    c = storage_coefficients(p, dt_h)
    return (c.a * soc_pct + c.b_ch_pct_per_kw * p_ch_kw + c.b_ds_pct_per_kw * p_ds_kw
            - 100.0 * drive_kwh / p.capacity_kwh)


# --- PV (eqn:pv) ------------------------------------------------------------------------------


def pv_forecast_kw(pv: PvParams, ghi_w_per_m2: np.ndarray, t_amb_c: np.ndarray) -> np.ndarray:
    """eqn:pv, clipped to the physical range: ≤ 0, and 0 when there is no irradiance."""
    g = np.asarray(ghi_w_per_m2, float)
    p = pv.beta0_kw + pv.beta1_kw_per_w_m2 * g + pv.beta2_kw_per_c * np.asarray(t_amb_c, float)
    return np.where(g > 0.0, np.minimum(p, 0.0), 0.0)


# --- building balance (eqn:SH_plus_DHW_power … eqn:net_exchange_min) ---------------------------


def net_exchange_kw(p_sh_kw, p_dhw_kw, p_bat_ch_kw, p_bat_ds_kw, p_ev_ch_kw, p_ev_ds_kw,
                    p_pv_kw, p_fix_kw):
    """eqn:SH_plus_DHW_power: P_btg + P_gtb = Σ asset powers (kW, import > 0)."""
    return (p_sh_kw + p_dhw_kw + p_bat_ch_kw + p_bat_ds_kw + p_ev_ch_kw + p_ev_ds_kw
            + p_pv_kw + p_fix_kw)


def split_exchange_kw(p_net_kw):
    """Split a net exchange into import P_gtb ≥ 0 and export P_btg ≤ 0 (mutually exclusive)."""
    p = np.asarray(p_net_kw, float)
    return np.maximum(p, 0.0), np.minimum(p, 0.0)
