"""Rooms as one linear RC network (air + slab node per room), integrated exactly.

State x = [T_air_0 … T_air_{R-1}, T_slab_0 … T_slab_{R-1}] in °C, capacitances C [kWh/K]:

    C·dx/dt = −L·x − g_amb ⊙ (x − T_amb) − g_bnd ⊙ (x − T_bnd) + q

L is the Laplacian of the internal links (air–slab in each room, air–air between adjacent rooms),
g_amb / g_bnd the conductances to ambient / the fixed boundary [kW/K] (window openings add to the
air nodes' g_amb), q the heat input per node [kW]. With q, T_amb and T_bnd held over a sub-step of
h hours, the exact zero-order-hold solution *and* the exact integral ∫x dt come from one matrix
exponential of the augmented system (Van Loan 1978), cached per set of open-window conductances.
Every heat flow over the step is then exact as well, so the energy bookkeeping closes to rounding:
Σ C·Δx = q·h − L·∫x − g_amb ⊙ (∫x − T_amb·h) − g_bnd ⊙ (∫x − T_bnd·h).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from prosumer_daemon.simulation.twin.params import Adjacency, RoomTwinParams


@dataclass(frozen=True)
class RoomBalance:
    """Heat flows of each room over an interval [kWh] (arrays over rooms, network order)."""

    heat_in_kwh: np.ndarray
    gains_kwh: np.ndarray
    loss_kwh: np.ndarray
    exchange_out_kwh: np.ndarray
    stored_delta_kwh: np.ndarray


class RoomNetwork:
    """The rooms' thermal network; :meth:`advance` integrates one sub-step and books the flows."""

    def __init__(self, rooms: tuple[RoomTwinParams, ...], adjacency: tuple[Adjacency, ...],
                 dt_h: float, t_air_c: np.ndarray, t_slab_c: np.ndarray, t_boundary_c: float):
        r = len(rooms)
        self.n_rooms = r
        self.dt_h = dt_h
        self.t_boundary_c = t_boundary_c
        index = {p.name: i for i, p in enumerate(rooms)}
        self.c_kwh_per_k = np.array([p.c_air_kwh_per_k for p in rooms]
                                    + [p.c_slab_kwh_per_k for p in rooms])
        lap = np.zeros((2 * r, 2 * r))

        def link(i: int, j: int, g: float) -> None:
            lap[i, i] += g
            lap[j, j] += g
            lap[i, j] -= g
            lap[j, i] -= g

        for i, p in enumerate(rooms):
            link(i, r + i, p.ua_air_slab_kw_per_k)
        for a in adjacency:
            link(index[a.room_a], index[a.room_b], a.ua_kw_per_k)
        self.lap_kw_per_k = lap
        self.g_amb_kw_per_k = np.array([p.ua_air_amb_kw_per_k for p in rooms]
                                       + [p.ua_slab_amb_kw_per_k for p in rooms])
        self.g_bnd_kw_per_k = np.array([p.ua_air_boundary_kw_per_k for p in rooms] + [0.0] * r)
        self.x = np.concatenate([np.asarray(t_air_c, float), np.asarray(t_slab_c, float)])
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self._u = np.zeros(2 * r + 2)
        self._zero_extra = np.zeros(r)
        self.reset_balance()

    # ---------------------------------------------------------------- discretisation
    def _matrices(self, extra_ua_kw_per_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, Q) with [x(h); ∫₀ʰx] = P·x(0) + Q·u, u = [q (2R), T_amb, T_bnd]."""
        key = extra_ua_kw_per_k.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        n = 2 * self.n_rooms
        m = n + 2
        g_amb = self.g_amb_kw_per_k + np.concatenate([extra_ua_kw_per_k, self._zero_extra])
        inv_c = 1.0 / self.c_kwh_per_k
        a = -inv_c[:, None] * (self.lap_kw_per_k + np.diag(g_amb + self.g_bnd_kw_per_k))
        b = inv_c[:, None] * np.column_stack([np.eye(n), g_amb, self.g_bnd_kw_per_k])
        big = np.zeros((2 * n + m, 2 * n + m))
        big[:n, :n] = a
        big[:n, n:n + m] = b
        big[n + m:, :n] = np.eye(n)
        e = expm(big * self.dt_h)
        p = np.vstack([e[:n, :n], e[n + m:, :n]])
        q = np.vstack([e[:n, n:n + m], e[n + m:, n:n + m]])
        self._cache[key] = (p, q)
        return p, q

    # ---------------------------------------------------------------- stepping
    def advance(self, q_air_kw: np.ndarray, q_slab_gain_kw: np.ndarray, phi_hp_kw: np.ndarray,
                t_amb_c: float, extra_ua_kw_per_k: np.ndarray | None) -> None:
        """One sub-step: gains into air/slab, heat-pump heat into the slabs, ambient held."""
        r = self.n_rooms
        extra = self._zero_extra if extra_ua_kw_per_k is None else extra_ua_kw_per_k
        p, q = self._matrices(extra)
        u = self._u
        u[:r] = q_air_kw
        u[r:2 * r] = q_slab_gain_kw + phi_hp_kw
        u[2 * r] = t_amb_c
        u[2 * r + 1] = self.t_boundary_c
        y = p @ self.x + q @ u
        n = 2 * r
        self.x = y[:n]
        xi = y[n:]
        h = self.dt_h
        self._heat_in += phi_hp_kw * h
        self._gains[:r] += q_air_kw * h
        self._gains[r:] += q_slab_gain_kw * h
        g_amb = self.g_amb_kw_per_k.copy()
        g_amb[:r] += extra
        self._loss += g_amb * (xi - t_amb_c * h)
        self._loss += self.g_bnd_kw_per_k * (xi - self.t_boundary_c * h)
        self._xi += xi

    # ---------------------------------------------------------------- bookkeeping
    def reset_balance(self) -> None:
        """Start a new bookkeeping interval at the current state."""
        n = 2 * self.n_rooms
        self._x0 = self.x.copy()
        self._heat_in = np.zeros(self.n_rooms)
        self._gains = np.zeros(n)
        self._loss = np.zeros(n)
        self._xi = np.zeros(n)

    def balance(self) -> RoomBalance:
        """Flows per room since :meth:`reset_balance` [kWh]; exchange via the internal links."""
        r = self.n_rooms

        def per_room(v: np.ndarray) -> np.ndarray:
            return v[:r] + v[r:]

        return RoomBalance(
            heat_in_kwh=self._heat_in.copy(),
            gains_kwh=per_room(self._gains),
            loss_kwh=per_room(self._loss),
            exchange_out_kwh=per_room(self.lap_kw_per_k @ self._xi),
            stored_delta_kwh=per_room(self.c_kwh_per_k * (self.x - self._x0)),
        )

    @property
    def t_air_c(self) -> np.ndarray:
        return self.x[: self.n_rooms]

    @property
    def t_slab_c(self) -> np.ndarray:
        return self.x[self.n_rooms:]
