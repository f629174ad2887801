"""Battery and EV battery of the twin: energy in kWh, AC-side power in kW (charge > 0).

Per sub-step of h hours the setpoint is clipped to the power limits (tapered linearly to zero
within ``taper_band_pct`` of full / empty, a CC-CV-like derating) and to what the stored energy
allows, so the state of charge never leaves 0–100 %:

    charge:     E ← E + η_ch·P·h,   P ≤ (E_max − E)/(η_ch·h)
    discharge:  E ← E + P·h/η_ds,   −P ≤ E·η_ds/h
    then self-discharge E ← E·(1 − s·h/24) with s the fraction per day.

The delivered power (what a meter on the AC side reads) is returned.
"""

from __future__ import annotations

from prosumer_daemon.simulation.twin.params import StorageTwinParams


class Storage:
    """One battery; ``e_kwh`` is the stored energy, ``soc_pct`` = 100·E/capacity."""

    def __init__(self, p: StorageTwinParams, soc_pct: float):
        if not 0.0 <= soc_pct <= 100.0:
            raise ValueError(f"initial SOC {soc_pct} % outside 0–100 %")
        self.p = p
        self.e_kwh = p.capacity_kwh * soc_pct / 100.0
        self._loss_frac_per_h = p.self_discharge_pct_per_day / 100.0 / 24.0

    @property
    def soc_pct(self) -> float:
        return 100.0 * self.e_kwh / self.p.capacity_kwh

    def limits_kw(self) -> tuple[float, float]:
        """(max charge, max discharge) power at the current SOC, both ≥ 0 [kW]."""
        p = self.p
        ch, ds = p.p_ch_max_kw, p.p_ds_max_kw
        band = p.taper_band_pct
        if band > 0:
            soc = self.soc_pct
            ch *= min(1.0, max(0.0, (100.0 - soc) / band))
            ds *= min(1.0, max(0.0, soc / band))
        return ch, ds

    def advance(self, p_set_kw: float, dt_h: float) -> float:
        """Apply ``p_set_kw`` for ``dt_h`` hours as far as possible; return the delivered power."""
        p = self.p
        ch, ds = self.limits_kw()
        if p_set_kw > 0:
            room = (p.capacity_kwh - self.e_kwh) / (p.eta_ch * dt_h)
            power = min(p_set_kw, ch, max(room, 0.0))
            self.e_kwh = min(self.e_kwh + p.eta_ch * power * dt_h, p.capacity_kwh)
        elif p_set_kw < 0:
            avail = self.e_kwh * p.eta_ds / dt_h
            power = -min(-p_set_kw, ds, max(avail, 0.0))
            self.e_kwh = max(self.e_kwh + power * dt_h / p.eta_ds, 0.0)
        else:
            power = 0.0
        if self._loss_frac_per_h:
            self.e_kwh *= 1.0 - self._loss_frac_per_h * dt_h
        return power

    def take_kwh(self, e_kwh: float) -> float:
        """Remove energy (a trip driven while away); return the part that was not there [kWh]."""
        short = max(e_kwh - self.e_kwh, 0.0)
        self.e_kwh = max(self.e_kwh - e_kwh, 0.0)
        return short
