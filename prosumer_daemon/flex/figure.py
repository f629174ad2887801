"""The envelope figure (as the paper's): available duration over start time and power, and the
energy bounds with the baseline's cumulative energy. Writes one PNG where told (matplotlib Agg).

Both panels share one time axis in local time (each labelled, the heat map's colour bar in its
own column so that the panels line up), the heat map's cells span their 15-min steps, cumulative
energies are drawn at the step boundaries, and the legends sit above the panels, off the data."""

from __future__ import annotations

from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

from prosumer_daemon.flex.messages import FlexEnvelope


def write_envelope_png(env: FlexEnvelope, path: Path, tz: str = "Europe/Zurich") -> Path:
    """Draw ``envelope_figure`` into the PNG ``path``."""
    envelope_figure(env, tz).savefig(path)
    return Path(path)


def envelope_figure(env: FlexEnvelope, tz: str = "Europe/Zurich"):
    """The envelope as a matplotlib ``Figure``: heat map of f(τ, P) over the energy bounds."""
    import matplotlib.dates as mdates
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    zone = ZoneInfo(tz)
    starts = [s.start.astimezone(zone) for s in env.steps]
    n = len(starts)
    step = starts[1] - starts[0] if n > 1 else None
    edges = [*starts, starts[-1] + step] if step is not None else [*starts, starts[-1]]
    x = mdates.date2num(edges)  # n + 1 step boundaries
    fig = Figure(figsize=(13, 8), dpi=110)
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(2, 2, height_ratios=[3, 2], width_ratios=[60, 1], wspace=0.03)
    ax1 = fig.add_subplot(gs[0, 0])
    ax2 = fig.add_subplot(gs[1, 0], sharex=ax1)
    cax = fig.add_subplot(gs[0, 1])
    if env.grid is not None:
        levels = np.asarray(env.grid.power_levels_kw, float)
        dur_h = np.asarray(env.grid.max_duration_steps, float).T * 0.25  # level × start
        dur_h[dur_h == 0] = np.nan
        dp = levels[1] - levels[0] if len(levels) > 1 else 1.0
        y = np.concatenate([levels - dp / 2, [levels[-1] + dp / 2]])
        mesh = ax1.pcolormesh(x, y, dur_h, cmap="viridis", shading="flat")
        fig.colorbar(mesh, cax=cax, label="available duration f(τ, P) [h]")
    else:
        cax.set_visible(False)
    ax1.step(x, [*env.baseline_kw, env.baseline_kw[-1]], where="post", color="w", lw=1.4,
             label="baseline (plan) power")
    ax1.set_ylabel("constant aggregate power P [kW]")
    ax1.set_title(f"Flexibility envelope from {starts[0]:%Y-%m-%d %H:%M %Z} "
                  f"(sequence {env.sequence}): how long each constant power can be held",
                  loc="left", fontsize=10)
    ax1.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize=8, facecolor="0.35",
               labelcolor="w", borderaxespad=0.2)
    bounds = env.energy_bounds
    base = np.concatenate([[0.0], np.cumsum(np.asarray(env.baseline_kw) * 0.25)])
    ax2.plot(x, bounds.upper_kwh, color="tab:red", label="E↑ upper bound")
    ax2.plot(x, bounds.lower_kwh, color="tab:blue", label="E↓ lower bound")
    ax2.plot(x, base, color="k", ls="--", label="baseline (plan)")
    ax2.set_ylabel("cumulative energy [kWh]")
    ax2.set_title("Cumulative energy of the flexible assets from the cycle's start [kWh]",
                  loc="left", fontsize=10)
    ax2.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=3, fontsize=8,
               borderaxespad=0.2)
    locator = mdates.AutoDateLocator(tz=zone, minticks=6, maxticks=14)
    formatter = mdates.ConciseDateFormatter(locator, tz=zone)
    for ax in (ax1, ax2):
        ax.xaxis.set_major_locator(locator)
        ax.xaxis.set_major_formatter(formatter)
        ax.tick_params(labelbottom=True)
        ax.grid(True, alpha=0.3)
    ax1.set_xlim(x[0], x[-1])
    ax2.set_xlabel(f"start time τ (local time, {tz})")
    fig.subplots_adjust(left=0.07, right=0.93, top=0.93, bottom=0.08, hspace=0.3)
    return fig
