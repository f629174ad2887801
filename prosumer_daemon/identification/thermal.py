"""Room and tank identification from a measured history table (pure, no IO).

Maps user column names onto the model roles of ``RoomParams`` / ``DhwParams`` and fits them with
``prosumer_daemon.identification.pem.fit_scalar_affine``. The caller gives the mapping because
histories differ in what they record.

**What "φ" is.** ``b_k_per_kw`` is per unit of the column mapped to the heating role. If that is
thermal power in kW, b is K per kW per base step, as ``RoomParams`` expects. Some homes only record
a heating signal instead, e.g. the Leprince et al. homes record the heating *supply temperature*
(°C). Then b is K per °C of that signal per step, and it can only go into ``RoomParams`` after the
signal has been converted to thermal power.

The history must be on the model base step (15 min by default). If it has a ``DatetimeIndex``, it
is reindexed onto the full regular grid, so that missing rows become NaN windows and are skipped.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from prosumer_daemon.identification.pem import FitResult, fit_scalar_affine

ROOM_ROLES = {"t_room_c": True, "phi_sh_kw": True, "t_amb_c": True, "ghi_w_per_m2": False}
TANK_ROLES = {"t_dhw_c": True, "phi_dhw_kw": True, "draw_l": False, "t_amb_c": False}

_ROOM_KEYS = {"phi_sh_kw": "b_k_per_kw", "t_amb_c": "e_amb", "ghi_w_per_m2": "e_irr_k_per_w_m2"}
_TANK_KEYS = {"phi_dhw_kw": "b_k_per_kw", "draw_l": "e_k_per_l", "t_amb_c": "e_amb"}


def _regular(history: pd.DataFrame, step_min: int) -> pd.DataFrame:
    if not isinstance(history.index, pd.DatetimeIndex) or history.empty:
        return history
    idx = history.index
    if idx.has_duplicates:
        raise ValueError("history index has duplicate timestamps")
    grid = pd.date_range(idx.min(), idx.max(), freq=pd.Timedelta(minutes=step_min))
    if not idx.isin(grid).all():
        raise ValueError(f"history timestamps are not on a regular {step_min}-min grid")
    return history.sort_index().reindex(grid)


def _columns(history: pd.DataFrame, mapping: Mapping[str, str], roles: Mapping[str, bool]
             ) -> dict[str, np.ndarray]:
    unknown = set(mapping) - set(roles)
    if unknown:
        raise ValueError(f"unknown roles {sorted(unknown)}; known: {sorted(roles)}")
    missing = [r for r, req in roles.items() if req and r not in mapping]
    if missing:
        raise ValueError(f"mapping lacks required roles {missing}")
    absent = [c for c in mapping.values() if c not in history.columns]
    if absent:
        raise ValueError(f"history lacks columns {absent}")
    return {r: history[mapping[r]].to_numpy(dtype=float) for r in roles if r in mapping}


def _identify(history, mapping, roles, state, keys, step_min, **fit_kw):
    cols = _columns(_regular(history, step_min), mapping, roles)
    y = cols.pop(state)
    fit = fit_scalar_affine(y, cols, **fit_kw)
    out = {key: (fit.coefficients[role] if role in cols else 0.0) for role, key in keys.items()}
    out["a"] = fit.coefficients["a"]
    out["c_k"] = fit.coefficients["c"]
    return out, fit


def identify_room(history: pd.DataFrame, mapping: Mapping[str, str], name: str,
                  step_min: int = 15, **fit_kw) -> tuple[dict, FitResult]:
    """Identify one room. ``mapping``: role → column, roles ``t_room_c``, ``phi_sh_kw`` (thermal
    kW or a heating signal, module docstring), ``t_amb_c`` and optional ``ghi_w_per_m2`` (W/m²;
    e_irr = 0 without it). ``fit_kw`` go to ``fit_scalar_affine`` (k_steps, delta, stride, …).

    Returns the ``RoomParams`` keyword arguments except ``band`` (``name``, ``a``,
    ``b_k_per_kw``, ``e_amb``, ``e_irr_k_per_w_m2``, ``c_k``) and the fit.
    """
    out, fit = _identify(history, mapping, ROOM_ROLES, "t_room_c", _ROOM_KEYS, step_min, **fit_kw)
    return {"name": name, **out}, fit


def identify_tank(history: pd.DataFrame, mapping: Mapping[str, str], step_min: int = 15,
                  **fit_kw) -> tuple[dict, FitResult]:
    """Identify the DHW tank. Roles: ``t_dhw_c``, ``phi_dhw_kw`` (thermal kW delivered, i.e.
    cop·p_max·on), optional ``draw_l`` (litres per base step) and ``t_amb_c``.

    Returns the ``DhwParams`` model coefficients (``a``, ``b_k_per_kw``, ``e_k_per_l``, ``e_amb``,
    ``c_k``; absent roles give 0) and the fit.
    """
    return _identify(history, mapping, TANK_ROLES, "t_dhw_c", _TANK_KEYS, step_min, **fit_kw)
