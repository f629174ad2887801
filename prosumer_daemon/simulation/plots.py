"""Figures of a virtual-experiment run, in the spirit of Cai & Heer's field-experiment figures.

``write_figures`` turns the per-step table of one closed-loop run (one row per control step,
see :mod:`prosumer_daemon.simulation.kpis` for the column conventions) into four PNG files:

* ``rooms.png``   – space heating: room temperatures with comfort bands, delivered and planned
  thermal power per room against the carbon intensity, cumulative comfort violation (K·h),
  ambient temperature and irradiance (paper: fig:exp_result_sh_emission_nov);
* ``dhw.png``     – domestic hot water: tank temperatures with band and draws, electric/thermal
  power with the planned on/off schedule against the carbon intensity (fig:exp_result_dhw_…);
* ``storage.png`` – battery SOC and battery power (separate panels), EV (with presence), PV
  and uncontrolled load (fig:exp_result_nonthermal_emission_nov);
* ``grid.png``    – net grid exchange against the carbon intensity, export shaded; its totals
  (import, export, emission) are those of ``kpis.json`` (``grid_totals``: the per-minute import
  and export of the plant, not the netted 15-min means the curve shows)
  (fig:exp_result_grid_emission_nov).

Window openings (``window_open.<room>``, the share of a step with a window open) are marked as a
strip at the foot of the room-temperature panel, and accepted DSO windows (``dso_windows``) are
shaded on every panel. Legends sit to the right of the axes, never over the data.

``write_comparison_figure`` draws cumulative emissions and net grid power of several
controllers (``--compare``).

Conventions: temperatures / SOCs are values at a step's end and are drawn at the step's end;
powers are step means and are drawn as steps over the step. Time is shown in Europe/Zurich
local time. NaNs leave gaps; missing columns are treated as all-NaN.

Only :class:`matplotlib.figure.Figure` is used (no pyplot, no global backend switch); PNGs are
rendered by the Agg canvas and written only to the paths the caller passes.
"""

from __future__ import annotations

from pathlib import Path
from zoneinfo import ZoneInfo

import matplotlib
import matplotlib.dates as mdates
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from prosumer_daemon.simulation.kpis import grid_totals

LOCAL_TZ = ZoneInfo("Europe/Zurich")
DPI = 110
WIDTH_IN = 14.0
ROW_IN = 2.2
CI_LABEL = "CI [gCO₂/kWh]"
DSO_COLOR = "tab:purple"


# --------------------------------------------------------------------------- helpers


class _Time:
    """Time axis of a run: step starts/ends (local, python datetimes) and the step length."""

    def __init__(self, df: pd.DataFrame):
        if len(df) == 0:
            raise ValueError("cannot plot an empty run")
        start = pd.DatetimeIndex(pd.to_datetime(df["start_utc"], utc=True))
        if len(start) > 1:
            dt = pd.Series(start).diff().dropna().median()
        else:
            dt = pd.Timedelta(minutes=15)
        if pd.isna(dt) or dt <= pd.Timedelta(0):
            dt = pd.Timedelta(minutes=15)
        self.dt = dt
        self.dt_h = dt / pd.Timedelta(hours=1)
        local = start.tz_convert(LOCAL_TZ)
        self.start = local.to_pydatetime()
        self.end = (local + dt).to_pydatetime()
        #: step edges (n+1) for step plots of step means
        self.edges = np.append(self.start, self.end[-1])


def _col(df: pd.DataFrame, name: str) -> np.ndarray:
    """Column as float array (NaN for missing column or non-numeric entries)."""
    if name not in df.columns:
        return np.full(len(df), np.nan)
    return pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)


def _ext(v: np.ndarray) -> np.ndarray:
    """Repeat the last value so a ``where='post'`` step plot covers the last step too."""
    return np.append(v, v[-1]) if len(v) else v


def _step(ax: Axes, tm: _Time, v: np.ndarray, **kw):
    """Step plot of step means over their steps."""
    (line,) = ax.step(tm.edges, _ext(v), where="post", **kw)
    return line


def _carbon(ax: Axes, tm: _Time, df: pd.DataFrame) -> Axes:
    """Carbon intensity (dashed black) on a twin y-axis of ``ax``."""
    tw = ax.twinx()
    _step(tw, tm, _col(df, "ci_g_per_kwh"), color="black", ls="--", lw=1.0,
          label="carbon intensity")
    tw.set_ylabel(CI_LABEL)
    return tw


def _legend(ax: Axes, *others: Axes, ncol: int = 1, loc: str = "upper left") -> None:
    """One legend for ``ax`` and its twins, to the right of the axes (clear of a twin's y-axis
    labels), so that it never covers data. ``ncol``/``loc`` are kept for callers; one column."""
    del ncol, loc
    handles, labels = ax.get_legend_handles_labels()
    for o in others:
        h, lab = o.get_legend_handles_labels()
        handles += h
        labels += lab
    seen: dict[str, object] = {}
    for h, lab in zip(handles, labels, strict=True):
        seen.setdefault(lab, h)
    if seen:
        x = 1.08  # the same for every panel (clear of a twin's y-axis labels): aligned
        top = others[-1] if others else ax
        top.legend(list(seen.values()), list(seen), loc="upper left", bbox_to_anchor=(x, 1.0),
                   borderaxespad=0.0, ncol=1, fontsize=8, framealpha=0.9)


def _dso(axes: list[Axes], windows) -> None:
    """Shade each accepted DSO window (start_utc, end_utc, power_kw) on every panel."""
    for ax in axes:
        for k, (start, end, _power_kw) in enumerate(windows):
            ax.axvspan(pd.Timestamp(start).tz_convert(LOCAL_TZ).to_pydatetime(),
                       pd.Timestamp(end).tz_convert(LOCAL_TZ).to_pydatetime(),
                       color=DSO_COLOR, alpha=0.12, lw=0,
                       label="DSO window (accepted)" if k == 0 and ax is axes[0] else None)
    if windows:
        top = axes[0]
        for start, end, power_kw in windows:
            mid = pd.Timestamp(start) + (pd.Timestamp(end) - pd.Timestamp(start)) / 2
            top.annotate(f"DSO {power_kw:+.1f} kW", (mid.tz_convert(LOCAL_TZ).to_pydatetime(),
                                                      0.97),
                         xycoords=("data", "axes fraction"), ha="center", va="top",
                         fontsize=7, color=DSO_COLOR)


def _windows_open(ax: Axes, tm: _Time, df: pd.DataFrame, rooms: list[str], colors) -> None:
    """Window openings of each room as a strip at the foot of ``ax``."""
    for r, col in zip(rooms, colors, strict=True):
        frac = np.nan_to_num(_col(df, f"window_open.{r}"), nan=0.0)
        if not np.any(frac > 0):
            continue
        mask = _run_mask(_ext(frac) > 0)
        ax.fill_between(tm.edges, 0.0, 0.07, where=mask, step="post", color=col, alpha=0.75,
                        lw=0, transform=ax.get_xaxis_transform(),
                        label=f"window open, room {r}")


def _figure(rows: int, tm: _Time, title: str) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=(WIDTH_IN, ROW_IN * rows), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0].tolist()
    locator = mdates.AutoDateLocator(tz=LOCAL_TZ, minticks=4, maxticks=12)
    formatter = mdates.ConciseDateFormatter(locator, tz=LOCAL_TZ)
    bottom = axes[-1]
    bottom.xaxis.set_major_locator(locator)
    bottom.xaxis.set_major_formatter(formatter)
    bottom.set_xlim(tm.edges[0], tm.edges[-1])
    bottom.set_xlabel("local time (Europe/Zurich)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    return path


def _colors(n: int) -> list:
    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _run_mask(mask: np.ndarray) -> np.ndarray:
    """A ``where`` mask over step edges for ``fill_between(step='post')``: also include the edge
    closing each selected step, so that single selected steps get their full width."""
    m = np.asarray(mask, dtype=bool).copy()
    m[1:] |= mask[:-1]
    return m


def _kh_below(t: np.ndarray, lo: np.ndarray, dt_h: float) -> np.ndarray:
    """Cumulative ∫ max(0, lo − T) dt [K·h]; NaN steps count as zero."""
    dev = np.where(np.isfinite(t) & np.isfinite(lo), np.maximum(lo - t, 0.0), 0.0)
    return np.cumsum(dev) * dt_h


# --------------------------------------------------------------------------- figures


def _rooms(df: pd.DataFrame, rooms: list[str], tm: _Time, title: str, windows=()) -> Figure:
    fig, (a, b, c, d, e) = _figure(5, tm, title)
    _dso([a, b, c, d, e], windows)
    cols = _colors(len(rooms))
    for r, col in zip(rooms, cols, strict=True):
        t = _col(df, f"t_room_c.{r}")
        lo, hi = _col(df, f"t_room_lo_c.{r}"), _col(df, f"t_room_hi_c.{r}")
        a.plot(tm.end, t, color=col, lw=1.3, label=f"room {r}")
        a.fill_between(tm.end, lo, hi, color=col, alpha=0.12, lw=0, step="pre")
        a.step(tm.end, lo, where="pre", color=col, lw=0.7, ls=":")
        a.step(tm.end, hi, where="pre", color=col, lw=0.7, ls=":")
        _step(b, tm, _col(df, f"phi_sh_kw.{r}"), color=col, lw=1.2, label=f"room {r}")
        _step(c, tm, _col(df, f"phi_sh_plan_kw.{r}"), color=col, lw=1.2, label=f"room {r}")
        d.plot(tm.end, _kh_below(t, lo, tm.dt_h), color=col, lw=1.3, label=f"room {r}")
    _windows_open(a, tm, df, rooms, cols)
    a.set_title("(a) Room temperatures [°C] with comfort bands (shaded / dotted: lo–hi); "
                "strip at the foot: a window open", loc="left", fontsize=10)
    a.set_ylabel("T [°C]")
    _legend(a, ncol=max(1, len(rooms)))
    b.set_title("(b) Delivered thermal power per room [kW]; dashed: carbon intensity",
                loc="left", fontsize=10)
    b.set_ylabel("P_th [kW]")
    _legend(b, _carbon(b, tm, df), ncol=len(rooms) + 1)
    c.set_title("(c) Planned thermal power per room (set point) [kW]; dashed: carbon intensity",
                loc="left", fontsize=10)
    c.set_ylabel("P_th [kW]")
    _legend(c, _carbon(c, tm, df), ncol=len(rooms) + 1)
    d.set_title("(d) Cumulative deviation below the lower comfort limit [K·h]",
                loc="left", fontsize=10)
    d.set_ylabel("[K·h]")
    d.set_ylim(bottom=0)
    _legend(d, ncol=max(1, len(rooms)))
    e.plot(tm.end, _col(df, "t_amb_c"), color="tab:blue", lw=1.2, label="ambient temperature")
    e.set_ylabel("T_amb [°C]")
    e2 = e.twinx()
    _step(e2, tm, _col(df, "ghi_w_per_m2"), color="tab:orange", lw=1.0,
          label="global horizontal irradiance")
    e2.set_ylabel("GHI [W/m²]")
    e2.set_ylim(bottom=0)
    e.set_title("(e) Ambient temperature [°C] and irradiance [W/m²]", loc="left", fontsize=10)
    _legend(e, e2, ncol=2)
    return fig


def _dhw(df: pd.DataFrame, tm: _Time, title: str, windows=()) -> Figure:
    fig, (a, b) = _figure(2, tm, title)
    _dso([a, b], windows)
    lo, hi = _col(df, "t_dhw_lo_c"), _col(df, "t_dhw_hi_c")
    a.fill_between(tm.end, lo, hi, color="tab:red", alpha=0.10, lw=0, step="pre",
                   label="band lo–hi")
    a.step(tm.end, lo, where="pre", color="tab:red", lw=0.7, ls=":")
    a.step(tm.end, hi, where="pre", color="tab:red", lw=0.7, ls=":")
    a.plot(tm.end, _col(df, "t_dhw_c"), color="tab:red", lw=1.4, label="average tank")
    a.plot(tm.end, _col(df, "t_dhw_top_c"), color="tab:purple", lw=1.0, alpha=0.8,
           label="tank top")
    a.set_ylabel("T [°C]")
    a2 = a.twinx()
    draw = np.nan_to_num(_col(df, "dhw_draw_l"), nan=0.0)
    width = tm.dt / pd.Timedelta(days=1)
    a2.bar(tm.start, draw, width=width, align="edge", color="tab:blue", alpha=0.45,
           label=f"draw [l/{tm.dt_h * 60:.0f} min]")
    a2.set_ylabel(f"draw [l/{tm.dt_h * 60:.0f} min]")
    a2.set_ylim(0, max(1.0, float(np.max(draw)) * 1.15) if len(draw) else 1.0)
    a.set_title("(a) DHW tank temperature [°C] with band, and hot-water draws (bars)",
                loc="left", fontsize=10)
    _legend(a, a2, ncol=4)

    on = _col(df, "dhw_on_cmd")
    on_mask = _run_mask(np.nan_to_num(_ext(on), nan=0.0) > 0.5)
    b.fill_between(tm.edges, 0, 1, where=on_mask, step="post", color="tab:green", alpha=0.18,
                   lw=0, transform=b.get_xaxis_transform(), label="planned ON (dhw_on_cmd)")
    _step(b, tm, _col(df, "p_dhw_kw"), color="tab:red", lw=1.3, label="electric (delivered)")
    _step(b, tm, _col(df, "phi_dhw_kw"), color="tab:orange", lw=1.0, alpha=0.9,
          label="thermal (delivered)")
    b.set_ylabel("P [kW]")
    b.set_ylim(bottom=0)
    b.set_title("(b) DHW power [kW]: delivered electric/thermal, planned on/off (shaded); "
                "dashed: carbon intensity", loc="left", fontsize=10)
    _legend(b, _carbon(b, tm, df), ncol=4)
    return fig


def _storage(df: pd.DataFrame, tm: _Time, title: str, windows=()) -> Figure:
    fig, (a, a2, b, c, d, e) = _figure(6, tm, title)
    _dso([a, a2, b, c, d, e], windows)
    a.plot(tm.end, _col(df, "soc_bat_pct"), color="tab:green", lw=1.4, label="battery SOC")
    a.set_ylabel("SOC [%]")
    a.set_ylim(-2, 102)
    a.set_title("(a) Battery SOC [%]", loc="left", fontsize=10)
    _legend(a)

    _step(a2, tm, _col(df, "p_bat_kw"), color="tab:blue", lw=1.2, label="delivered")
    _step(a2, tm, _col(df, "p_bat_cmd_kw"), color="tab:orange", lw=1.0, ls="--",
          label="commanded")
    a2.axhline(0, color="grey", lw=0.6)
    a2.set_ylabel("P [kW]")
    a2.set_title("(b) Battery power [kW] (+ charge / − discharge)", loc="left", fontsize=10)
    _legend(a2)

    _step(b, tm, _col(df, "p_ev_kw"), color="tab:blue", lw=1.2, label="delivered")
    _step(b, tm, _col(df, "p_ev_cmd_kw"), color="tab:orange", lw=1.0, ls="--",
          label="commanded")
    b.axhline(0, color="grey", lw=0.6)
    b.set_ylabel("P [kW]")
    b.set_title("(c) EV charging / discharging power [kW] (+ charge / − discharge)",
                loc="left", fontsize=10)
    _legend(b, ncol=2)

    c.plot(tm.end, _col(df, "soc_ev_pct"), color="tab:green", lw=1.4, label="EV SOC")
    c.set_ylabel("SOC [%]")
    c.set_ylim(-2, 102)
    c2 = c.twinx()
    _step(c2, tm, _col(df, "ev_connected"), color="black", ls="--", lw=1.0,
          label="connected (1) / away (0)")
    c2.set_ylim(-0.05, 1.05)
    c2.set_ylabel("connected [-]")
    c.set_title("(d) EV SOC [%]; dashed: EV presence at the charger", loc="left", fontsize=10)
    _legend(c, c2, ncol=2)

    _step(d, tm, _col(df, "p_pv_kw"), color="goldenrod", lw=1.3, label="delivered")
    _step(d, tm, _col(df, "p_pv_forecast_kw"), color="tab:grey", lw=1.0, ls="--",
          label="forecast (first step)")
    d.set_ylabel("P [kW]")
    d.set_title("(e) PV power [kW] (negative = generation)", loc="left", fontsize=10)
    _legend(d, ncol=2, loc="lower left")

    _step(e, tm, _col(df, "p_fix_kw"), color="tab:brown", lw=1.2, label="uncontrolled load")
    e.set_ylabel("P [kW]")
    e.set_ylim(bottom=0)
    e.set_title("(f) Uncontrolled (fixed) electric load [kW]", loc="left", fontsize=10)
    _legend(e, ncol=1)
    return fig


def _emission_kg(df: pd.DataFrame, dt_h: float) -> np.ndarray:
    """Cumulative emission [kg] = Σ ci·import·Δt / 1000; NaN steps count as zero."""
    step = _col(df, "ci_g_per_kwh") * _col(df, "p_gtb_kw") * dt_h / 1000.0
    return np.cumsum(np.nan_to_num(step, nan=0.0))


def _grid(df: pd.DataFrame, tm: _Time, title: str, windows=()) -> Figure:
    fig, (a,) = _figure(1, tm, title)
    fig.set_size_inches(WIDTH_IN, 3.4)
    _dso([a], windows)
    p = _col(df, "p_net_kw")
    width = tm.dt / pd.Timedelta(days=1)
    # the bars are the per-minute import and export (their areas are kpis.json's totals); a
    # step with both has a bar each way, and the net line between them
    a.bar(tm.start, np.nan_to_num(_col(df, "p_gtb_kw"), nan=0.0), width=width, align="edge",
          color="tab:blue", alpha=0.18, lw=0, label="import (per-minute, mean)")
    a.bar(tm.start, np.nan_to_num(_col(df, "p_btg_kw"), nan=0.0), width=width, align="edge",
          color="tab:green", alpha=0.35, lw=0, label="export (per-minute, mean)")
    _step(a, tm, p, color="tab:blue", lw=1.2, label="net grid power")
    a.axhline(0, color="grey", lw=0.6)
    a.set_ylabel("P_net [kW]")
    tot = grid_totals(df, tm.dt_h)
    a.set_title(f"Net grid power [kW], {tm.dt_h * 60:.0f}-min means (+ import / − export); "
                f"dashed: carbon intensity. Totals as kpis.json (shaded: per-minute import / "
                f"export): import {tot['import_kwh']:.2f} kWh, export {tot['export_kwh']:.2f} "
                f"kWh, emission {tot['emission_kg']:.2f} kgCO₂", loc="left", fontsize=9)
    _legend(a, _carbon(a, tm, df), ncol=4)
    return fig


# --------------------------------------------------------------------------- public API


def run_figures(df: pd.DataFrame, rooms: list[str], title: str = "",
                dso_windows=()) -> dict[str, Figure]:
    """The figures of a run by file name (``rooms.png``, ``dhw.png``, ``storage.png``,
    ``grid.png``), not yet laid out or saved. ``dso_windows``: accepted DSO windows as
    (start_utc, end_utc, power_kw), shaded on every panel."""
    df = df.reset_index(drop=True)
    tm = _Time(df)
    w = [(s, e, float(p)) for s, e, p in dso_windows]
    return {"rooms.png": _rooms(df, list(rooms), tm, title, w),
            "dhw.png": _dhw(df, tm, title, w),
            "storage.png": _storage(df, tm, title, w),
            "grid.png": _grid(df, tm, title, w)}


def write_figures(df: pd.DataFrame, rooms: list[str], out_dir: Path,
                  title: str = "", dso_windows=()) -> list[Path]:
    """Write ``run_figures`` into ``out_dir`` (created if needed); their paths in that order."""
    out_dir = Path(out_dir)
    return [_save(fig, out_dir / name)
            for name, fig in run_figures(df, rooms, title, dso_windows).items()]


def write_comparison_figure(runs: dict[str, pd.DataFrame], out_path: Path) -> Path:
    """Cumulative emission [kg] and net grid power [kW] of several controllers' runs
    (one line per run) in one PNG at ``out_path``."""
    runs = {k: v.reset_index(drop=True) for k, v in runs.items() if len(v)}
    if not runs:
        raise ValueError("no non-empty runs to compare")
    times = {k: _Time(v) for k, v in runs.items()}
    first = min(times.values(), key=lambda t: t.edges[0])
    last = max(times.values(), key=lambda t: t.edges[-1])
    fig, (a, b) = _figure(2, first, "Controller comparison")
    fig.set_size_inches(WIDTH_IN, ROW_IN * 2.5)
    b.set_xlim(first.edges[0], last.edges[-1])
    for (name, df), col in zip(runs.items(), _colors(len(runs)), strict=True):
        tm = times[name]
        em = _emission_kg(df, tm.dt_h)
        a.plot(tm.edges, np.insert(em, 0, 0.0), color=col, lw=1.5,
               label=f"{name} ({em[-1]:.2f} kg)")
        _step(b, tm, _col(df, "p_net_kw"), color=col, lw=1.0, alpha=0.85, label=name)
    a.set_ylabel("emission [kgCO₂]")
    a.set_ylim(bottom=0)
    a.set_title("(a) Cumulative emission of grid import [kgCO₂]", loc="left", fontsize=10)
    _legend(a, ncol=min(4, len(runs)))
    b.axhline(0, color="grey", lw=0.6)
    b.set_ylabel("P_net [kW]")
    b.set_title("(b) Net grid power [kW] (+ import / − export)", loc="left", fontsize=10)
    _legend(b, ncol=min(4, len(runs)))
    return _save(fig, Path(out_path))
