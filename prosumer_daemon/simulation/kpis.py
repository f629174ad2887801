"""Key performance indicators of a closed-loop run, from its per-step table. Pure.

The table has one row per control step (``dt_h`` each) with the plant's *true* values:
``ci_g_per_kwh``, ``p_gtb_kw`` (import ≥ 0), ``p_btg_kw`` (export ≤ 0), ``p_pv_kw`` (≤ 0),
``t_room_c.<room>`` with ``t_room_lo_c.<room>`` / ``t_room_hi_c.<room>`` (state and band at the
step's end), ``t_dhw_c`` with ``t_dhw_lo_c`` / ``t_dhw_hi_c``, and ``solve_s``, ``fallback``.

emission = Σ ci·import·Δt; consumed electricity = import + PV production − export;
average footprint = emission ÷ consumed; comfort = ∫ max(0, lo − T) dt [K·h] per room.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class EvDeparture:
    """One departure: the SOC the EV left with, its target and whether the target was reachable
    (enough connected time at full power from the arrival SOC)."""

    departure_utc: str
    soc_pct: float
    target_soc_pct: float
    reachable: bool
    shortfall_kwh: float


def grid_totals(df: pd.DataFrame, dt_h: float) -> dict[str, float]:
    """Import, export [kWh] and emission [kg] of a run's table: the per-step means of the
    plant's per-minute import ``p_gtb_kw`` and export ``p_btg_kw`` (not netted within a step,
    unlike ``p_net_kw``), the import at the step's carbon intensity."""
    ci = df["ci_g_per_kwh"].to_numpy(float)
    imp = df["p_gtb_kw"].to_numpy(float)
    exp = df["p_btg_kw"].to_numpy(float)
    return {"import_kwh": float(np.sum(imp) * dt_h), "export_kwh": float(-np.sum(exp) * dt_h),
            "emission_kg": float(np.sum(ci * imp) * dt_h / 1000.0)}


def kpis(df: pd.DataFrame, rooms: list[str], dt_h: float,
         departures: list[EvDeparture] | None = None) -> dict:
    """The KPI dictionary (keys as the virtual experiment's kpis.json)."""
    pv = df["p_pv_kw"].to_numpy(float)
    grid = grid_totals(df, dt_h)
    emission_kg, import_kwh, export_kwh = (grid["emission_kg"], grid["import_kwh"],
                                           grid["export_kwh"])
    pv_kwh = float(-np.sum(pv) * dt_h)
    consumed = import_kwh + pv_kwh - export_kwh
    comfort, overheat = {}, {}
    for r in rooms:
        t = df[f"t_room_c.{r}"].to_numpy(float)
        comfort[r] = float(np.sum(np.maximum(df[f"t_room_lo_c.{r}"].to_numpy(float) - t, 0.0))
                           * dt_h)
        overheat[r] = float(np.sum(np.maximum(t - df[f"t_room_hi_c.{r}"].to_numpy(float), 0.0))
                            * dt_h)
    td = df["t_dhw_c"].to_numpy(float)
    dhw_below = float(np.sum(np.maximum(df["t_dhw_lo_c"].to_numpy(float) - td, 0.0)) * dt_h)
    dhw_above = float(np.sum(np.maximum(td - df["t_dhw_hi_c"].to_numpy(float), 0.0)) * dt_h)
    solve = df["solve_s"].to_numpy(float)
    solve = solve[np.isfinite(solve)]
    deps = departures or []
    return {
        "emission_kg": emission_kg,
        "avg_footprint_g_per_kwh": emission_kg * 1000.0 / consumed if consumed > 0 else None,
        "import_kwh": import_kwh,
        "export_kwh": export_kwh,
        "pv_kwh": pv_kwh,
        "consumed_kwh": consumed,
        "comfort_kh": comfort,
        "overheat_kh": overheat,
        "dhw_violation_kh": dhw_below + dhw_above,
        "dhw_below_kh": dhw_below,
        "dhw_above_kh": dhw_above,
        "ev_departure_shortfall_kwh": float(sum(d.shortfall_kwh for d in deps)),
        "ev_departure_shortfall_reachable_kwh": float(sum(d.shortfall_kwh for d in deps
                                                          if d.reachable)),
        "ev_departures": len(deps),
        "cycles": int(len(df)),
        "solve_s_median": float(np.median(solve)) if len(solve) else None,
        "solve_s_max": float(np.max(solve)) if len(solve) else None,
        "fallbacks": dict(Counter(str(x) for x in df["fallback"])),
    }


def reduction_pct(value: float, reference: float) -> float:
    """How much lower ``value`` is than ``reference``, in % of the reference."""
    return 100.0 * (reference - value) / reference if reference else float("nan")


def reductions(runs: dict[str, dict],
               baselines: tuple[str, ...] = ("baseline", "selfconsumption")
               ) -> dict[str, dict]:
    """Per controller (``runs``: name → kpis): reduction of emission vs each baseline present
    (raw and storage-corrected), vs the stronger one (lower corrected emission), and the gap to
    ``perfect`` (raw and corrected); ``simulate``'s comparison and the fleet table share it."""
    bases = [b for b in baselines if b in runs]
    stronger = min(bases, key=lambda b: runs[b]["emission_kg_corrected"]) if bases else None
    out = {}
    for name, k in runs.items():
        e = {}
        for b in bases:
            e[f"reduction_vs_{b}_pct"] = reduction_pct(k["emission_kg"], runs[b]["emission_kg"])
            e[f"reduction_corrected_vs_{b}_pct"] = reduction_pct(
                k["emission_kg_corrected"], runs[b]["emission_kg_corrected"])
        if stronger is not None:
            e["stronger_baseline"] = stronger
            e["reduction_vs_stronger_pct"] = e[f"reduction_vs_{stronger}_pct"]
            e["reduction_corrected_vs_stronger_pct"] = e[f"reduction_corrected_vs_{stronger}_pct"]
        if "perfect" in runs:
            e["gap_to_perfect_pct"] = -reduction_pct(k["emission_kg"],
                                                     runs["perfect"]["emission_kg"])
            e["gap_to_perfect_corrected_pct"] = -reduction_pct(
                k["emission_kg_corrected"], runs["perfect"]["emission_kg_corrected"])
        out[name] = e
    return out


def stored_change_kwh(params, start, end, df: pd.DataFrame) -> dict[str, float]:
    """The change in stored energy from twin state ``start`` to ``end`` (``TwinState``), as the
    electricity it took or would take: rooms (air and slab) C·ΔT and the tank C·ΔT divided by the
    run's own mean COPs (heat ÷ electricity of ``df``), battery and EV ΔE·η_ds (what the stored
    energy gives back). ``params``: the ``TwinParams`` (the plant's true capacities)."""
    dt = 0.25
    phi_sh = sum(df[c].sum() for c in df.columns if c.startswith("phi_sh_kw.")) * dt
    p_sh = df["p_sh_kw"].sum() * dt
    cop_sh = phi_sh / p_sh if p_sh > 1e-9 else 3.0
    p_dhw = df["p_dhw_kw"].sum() * dt
    cop_dhw = df["phi_dhw_kw"].sum() * dt / p_dhw if p_dhw > 1e-9 else 2.5
    rooms_kwh_th = sum(r.c_air_kwh_per_k * (end.t_air_c[r.name] - start.t_air_c[r.name])
                       + r.c_slab_kwh_per_k * (end.t_slab_c[r.name] - start.t_slab_c[r.name])
                       for r in params.rooms)
    tank = params.dhw
    c_tank = tank.volume_l * tank.rho_cp_kj_per_l_k / 3600.0  # kWh/K for the whole tank
    tank_kwh_th = c_tank * (end.t_dhw_avg_c - start.t_dhw_avg_c)
    out = {"rooms": rooms_kwh_th / cop_sh, "tank": tank_kwh_th / cop_dhw,
           "battery": (end.e_bat_kwh - start.e_bat_kwh) * params.battery.eta_ds,
           "ev": (end.e_ev_kwh - start.e_ev_kwh) * params.ev.eta_ds}
    out["total"] = float(sum(out.values()))
    return {k: float(v) for k, v in out.items()}


def storage_corrected(k: dict, df: pd.DataFrame, stored: dict[str, float]) -> dict:
    """``emission_kg_corrected``: the emission with the change in stored energy credited (more
    stored at the end) or debited at the period's mean import carbon intensity."""
    imp = df["p_gtb_kw"].to_numpy(float)
    ci = df["ci_g_per_kwh"].to_numpy(float)
    mean_ci = float(np.sum(imp * ci) / np.sum(imp)) if np.sum(imp) > 0 else float(np.mean(ci))
    return {"emission_kg_corrected": k["emission_kg"] - stored["total"] * mean_ci / 1000.0,
            "stored_change_kwh_el": stored, "mean_import_ci_g_per_kwh": mean_ci}
