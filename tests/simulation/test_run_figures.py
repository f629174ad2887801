"""The run figures (issue 15 item 5): legends off the data, room 273's window openings marked,
DSO windows shaded on every panel, battery SOC and power on separate panels, the grid figure's
totals those of kpis.json (per-minute import/export, not the netted 15-min means)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from prosumer_daemon.simulation.kpis import grid_totals, kpis
from prosumer_daemon.simulation.plots import DSO_COLOR, run_figures

ROOMS = ["272", "273", "274"]
N = 96


@pytest.fixture(scope="module")
def table() -> pd.DataFrame:
    """One day on 15 min: a net curve that both imports and exports within steps, room 273's
    window open 09:30–12:00 local (08:30–11:00 UTC)."""
    t = pd.date_range("2021-11-14T23:00Z", periods=N, freq="15min")
    rng = np.random.default_rng(0)
    gtb = np.abs(rng.normal(0.8, 0.5, N))
    btg = -np.abs(rng.normal(0.3, 0.3, N))  # per-minute export inside importing steps too
    df = pd.DataFrame({"start_utc": t, "ci_g_per_kwh": 120 + 30 * np.sin(np.arange(N) / 9),
                       "p_gtb_kw": gtb, "p_btg_kw": btg, "p_net_kw": gtb + btg,
                       "p_pv_kw": -np.clip(np.sin((np.arange(N) - 30) / 20), 0, None),
                       "soc_bat_pct": np.linspace(20, 80, N), "p_bat_kw": rng.normal(0, 2, N),
                       "t_dhw_c": 55.0, "t_dhw_lo_c": 45.0, "t_dhw_hi_c": 60.0,
                       "solve_s": 0.1, "fallback": "mpc", "t_amb_c": 5.0,
                       "ghi_w_per_m2": 0.0})
    for r in ROOMS:
        df[f"t_room_c.{r}"] = 22.3
        df[f"t_room_lo_c.{r}"], df[f"t_room_hi_c.{r}"] = 22.0, 23.0
        df[f"window_open.{r}"] = 0.0
    local = t.tz_convert("Europe/Zurich")
    open_ = (local.hour * 60 + local.minute >= 9 * 60 + 30) & (local.hour < 12)
    df.loc[open_, "window_open.273"] = 1.0
    return df


WINDOW = (pd.Timestamp("2021-11-15T16:00Z").to_pydatetime(),
          pd.Timestamp("2021-11-15T17:00Z").to_pydatetime(), 2.5)


@pytest.fixture(scope="module")
def figures(table):
    figs = run_figures(table, ROOMS, "test", dso_windows=[WINDOW])
    for fig in figs.values():
        fig.tight_layout()
        fig.canvas.draw()
    return figs


def panels(fig):
    """The primary axes (twins share their host's position)."""
    seen, out = set(), []
    for ax in fig.axes:
        pos = tuple(np.round(ax.get_position().bounds, 4))
        if pos not in seen:
            seen.add(pos)
            out.append(ax)
    return out


def test_legends_sit_right_of_the_data(figures):
    for name, fig in figures.items():
        for ax in fig.axes:
            legend = ax.get_legend()
            if legend is None:
                continue
            data = ax.get_window_extent()
            assert legend.get_window_extent().x0 >= data.x1, name  # never over the data


def test_window_openings_of_room_273_are_marked(figures, table):
    a = panels(figures["rooms.png"])[0]
    labels = [t.get_text() for t in a.get_legend().get_texts()]
    strips = [c for c in a.collections if c.get_label() == "window open, room 273"]
    assert len(strips) == 1 and len(strips[0].get_paths()) == 1  # one opening, one strip
    assert "window open, room 273" in labels
    assert "window open, room 272" not in labels  # nothing opened there


def test_dso_windows_are_shaded_on_every_panel(figures):
    import matplotlib.colors as mcolors

    for name, fig in figures.items():
        for ax in panels(fig):
            spans = [p for p in ax.patches if mcolors.same_color(p.get_facecolor()[:3],
                                                                 mcolors.to_rgb(DSO_COLOR))]
            assert len(spans) == 1, (name, ax.get_title())


def test_battery_soc_and_power_have_their_own_panels(figures):
    axes = panels(figures["storage.png"])
    assert len(axes) == 6
    assert axes[0].get_ylabel() == "SOC [%]" and "Battery SOC" in axes[0].get_title(loc="left")
    assert axes[1].get_ylabel() == "P [kW]" and "Battery power" in axes[1].get_title(loc="left")
    twins_of_soc = [ax for ax in figures["storage.png"].axes if ax is not axes[0]
                    and np.allclose(ax.get_position().bounds, axes[0].get_position().bounds)]
    assert twins_of_soc == []  # no second y axis: 0 kW no longer sits at SOC 50 %


def test_grid_totals_are_those_of_kpis(figures, table):
    k = kpis(table, ROOMS, 0.25)
    tot = grid_totals(table, 0.25)
    assert tot["import_kwh"] == pytest.approx(k["import_kwh"], rel=1e-12)
    assert tot["export_kwh"] == pytest.approx(k["export_kwh"], rel=1e-12)
    assert tot["emission_kg"] == pytest.approx(k["emission_kg"], rel=1e-12)
    netted = float(np.sum(np.clip(table["p_net_kw"], 0, None)) * 0.25)
    assert netted < k["import_kwh"] - 1.0  # the 15-min net would have disagreed
    title = panels(figures["grid.png"])[0].get_title(loc="left")
    assert f"import {k['import_kwh']:.2f} kWh, export {k['export_kwh']:.2f} kWh" in title
    assert f"emission {k['emission_kg']:.2f} kgCO₂" in title
