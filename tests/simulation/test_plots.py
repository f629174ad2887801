"""Figures of a virtual-experiment run: the PNGs are written, valid and non-trivial."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from prosumer_daemon.simulation.plots import write_comparison_figure, write_figures

ROOMS = ["272", "273"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NAMES = ["rooms.png", "dhw.png", "storage.png", "grid.png"]


def _frame(days: float = 2.0, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    n = int(days * 96)
    start = pd.date_range("2020-11-16 00:00", periods=n, freq="15min", tz="UTC")
    h = (start.hour + start.minute / 60).to_numpy(float)
    day = np.clip(np.sin((h - 6) / 12 * np.pi), 0, None)
    ci = 120 + 60 * np.cos((h - 19) / 24 * 2 * np.pi) + rng.normal(0, 5, n)
    on = (rng.random(n) < 0.2).astype(float)
    p_pv = -4.0 * day
    p_fix = 0.3 + 0.4 * rng.random(n)
    p_bat = 2.0 * np.sin(h / 24 * 2 * np.pi)
    ev_conn = ((h < 7) | (h > 18)).astype(float)
    p_ev = 3.0 * ev_conn * (ci < 120)
    p_dhw = 1.5 * on
    p_sh = 1.0 + 0.5 * rng.random(n)
    p_net = p_fix + p_pv + p_bat + p_ev + p_dhw + p_sh
    df = pd.DataFrame({
        "start_utc": list(start),
        "ci_g_per_kwh": ci,
        "t_amb_c": 5 + 4 * day,
        "ghi_w_per_m2": 400 * day,
        "p_sh_kw": p_sh,
        "p_dhw_kw": p_dhw,
        "phi_dhw_kw": 3.5 * p_dhw,
        "dhw_on_cmd": on,
        "t_dhw_c": 50 + 3 * np.sin(h / 24 * 2 * np.pi),
        "t_dhw_top_c": 53 + 3 * np.sin(h / 24 * 2 * np.pi),
        "t_dhw_lo_c": np.where(h < 6, 50.0, 45.0),
        "t_dhw_hi_c": np.full(n, 60.0),
        "dhw_draw_l": np.where(rng.random(n) < 0.1, rng.uniform(2, 30, n), 0.0),
        "soc_bat_pct": 50 + 30 * np.sin(h / 24 * 2 * np.pi),
        "p_bat_kw": p_bat,
        "p_bat_cmd_kw": p_bat + rng.normal(0, 0.1, n),
        "soc_ev_pct": 40 + 40 * ev_conn,
        "p_ev_kw": p_ev,
        "p_ev_cmd_kw": p_ev,
        "ev_connected": ev_conn,
        "p_pv_kw": p_pv,
        "p_pv_forecast_kw": p_pv * 0.9,
        "p_fix_kw": p_fix,
        "p_net_kw": p_net,
        "p_gtb_kw": np.clip(p_net, 0, None),
        "p_btg_kw": np.clip(p_net, None, 0),
        "p_flex_kw": p_net - p_fix - p_pv,
        "solve_s": rng.uniform(0.05, 0.3, n),
        "status": ["optimal"] * n,
        "fallback": [""] * n,
    })
    for k, r in enumerate(ROOMS):
        df[f"t_room_c.{r}"] = 21.5 + k * 0.5 + np.sin(h / 24 * 2 * np.pi) + rng.normal(0, .1, n)
        df[f"t_room_lo_c.{r}"] = np.where((h > 7) & (h < 22), 21.0, 19.0)
        df[f"t_room_hi_c.{r}"] = np.where((h > 7) & (h < 22), 24.0, 26.0)
        df[f"phi_sh_kw.{r}"] = 1.5 * p_sh / 2
        df[f"phi_sh_plan_kw.{r}"] = 1.6 * p_sh / 2
    return df


def _assert_pngs(paths: list[Path], out: Path) -> None:
    assert [p.name for p in paths] == NAMES
    for p in paths:
        assert p.parent == out
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC, p
        assert len(data) > 5_000, (p, len(data))


def test_write_figures(tmp_path: Path) -> None:
    out = tmp_path / "figs"
    paths = write_figures(_frame(), ROOMS, out, title="test run")
    _assert_pngs(paths, out)
    assert sorted(x.name for x in out.iterdir()) == sorted(NAMES)


def test_write_figures_with_nans_and_short_run(tmp_path: Path) -> None:
    df = _frame(days=0.25, seed=1)
    rng = np.random.default_rng(2)
    num = [c for c in df.columns if c not in ("start_utc", "status", "fallback")]
    for c in num:
        df.loc[rng.random(len(df)) < 0.2, c] = np.nan
    df["p_pv_forecast_kw"] = np.nan            # an all-NaN column
    df = df.drop(columns=["t_dhw_top_c"])      # a missing column
    paths = write_figures(df, ROOMS, tmp_path)
    _assert_pngs(paths, tmp_path)


def test_single_row(tmp_path: Path) -> None:
    paths = write_figures(_frame().iloc[:1], ROOMS, tmp_path)
    _assert_pngs(paths, tmp_path)


def test_empty_frame_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_figures(_frame().iloc[:0], ROOMS, tmp_path)


def test_comparison_figure(tmp_path: Path) -> None:
    runs = {"emission MPC": _frame(seed=0), "rule-based": _frame(seed=3).iloc[:150]}
    out = write_comparison_figure(runs, tmp_path / "cmp" / "compare.png")
    assert out == tmp_path / "cmp" / "compare.png"
    data = out.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 5_000
