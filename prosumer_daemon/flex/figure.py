"""The envelope figure (as the paper's): available duration over start time and power, and the
energy bounds with the baseline's cumulative energy. Writes one PNG where told (matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

from prosumer_daemon.flex.messages import FlexEnvelope


def write_envelope_png(env: FlexEnvelope, path: Path, tz: str = "Europe/Zurich") -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    zone = ZoneInfo(tz)
    starts = [s.start.astimezone(zone) for s in env.steps]
    n = len(starts)
    bounds_t = [*starts, starts[-1] + (starts[-1] - starts[-2] if n > 1 else starts[0] - starts[0])]
    levels = np.asarray(env.grid.power_levels_kw, float) if env.grid else np.array([])
    fig = Figure(figsize=(12, 8), dpi=110)
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    if env.grid is not None:
        dur_h = np.asarray(env.grid.max_duration_steps, float).T * 0.25  # level × start
        dur_h[dur_h == 0] = np.nan
        x = np.arange(n + 1)
        dp = levels[1] - levels[0] if len(levels) > 1 else 1.0
        y = np.concatenate([levels - dp / 2, [levels[-1] + dp / 2]])
        mesh = ax1.pcolormesh(x, y, dur_h, cmap="viridis", shading="flat")
        fig.colorbar(mesh, ax=ax1, label="available duration f(τ, P) [h]")
        ax1.plot(np.arange(n) + 0.5, env.baseline_kw, color="w", lw=1.2, label="baseline (plan)")
        ax1.set_ylabel("constant aggregate power P [kW]")
        ax1.legend(loc="upper right", fontsize=8)
        ax1.set_title(f"Flexibility envelope from {starts[0]:%Y-%m-%d %H:%M %Z} "
                      f"(sequence {env.sequence})")
    ax2.plot(np.arange(n + 1), env.energy_bounds.upper_kwh, color="tab:red", label="E↑ upper")
    ax2.plot(np.arange(n + 1), env.energy_bounds.lower_kwh, color="tab:blue", label="E↓ lower")
    base = np.concatenate([[0.0], np.cumsum(np.asarray(env.baseline_kw) * 0.25)])
    ax2.plot(np.arange(n + 1), base, color="k", ls="--", label="baseline")
    ax2.set_ylabel("cumulative energy [kWh]")
    ax2.legend(loc="upper left", fontsize=8)
    ticks = list(range(0, n + 1, 8))
    ax2.set_xticks(ticks)
    ax2.set_xticklabels([f"{bounds_t[i]:%H:%M}" for i in ticks], fontsize=8)
    ax2.set_xlabel(f"start time τ (local, {tz})")
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)
