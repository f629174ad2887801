"""`prosumer-daemon envelope`: the JSON keys issue 4 fixes, consistency, and the figure."""

import json

import numpy as np
from typer.testing import CliRunner

from prosumer_daemon.cli import app
from prosumer_daemon.flex.bands import Bands, duration_steps
from prosumer_daemon.flex.wire import parse_message


def test_envelope_json_and_png(tmp_path):
    out, png = tmp_path / "env.json", tmp_path / "env.png"
    res = CliRunner().invoke(app, ["envelope", "--config", "config/site.example.yaml", "--at",
                                   "2021-11-20T14:30:00Z", "--json", str(out), "--png",
                                   str(png)])
    assert res.exit_code == 0, res.output
    d = json.loads(out.read_text())
    n = len(d["steps"])
    assert n == 96 and {"start", "dt_h"} <= set(d["steps"][0])
    assert len(d["baseline_kw"]) == n
    up, lo = np.array(d["energy_bounds"]["upper_kwh"]), np.array(d["energy_bounds"]["lower_kwh"])
    assert len(up) == len(lo) == n + 1 and up[0] == lo[0] == 0.0
    assert np.all(lo <= up + 1e-9)
    base = np.concatenate([[0.0], np.cumsum(np.array(d["baseline_kw"]) * 0.25)])
    assert np.all(lo <= base + 1e-6) and np.all(base <= up + 1e-6)
    assert len(d["power_limits_kw"]["min"]) == len(d["power_limits_kw"]["max"]) == n
    assert len(d["bands"]) == n and all(b[0] <= b[1] for row in d["bands"] for b in row)
    grid = np.array(d["grid"]["max_duration_steps"])
    assert grid.shape == (n, len(d["grid"]["power_levels_kw"]))
    # the grid form equals f(τ, P) from the bands
    bands = Bands.from_lists([[tuple(b) for b in row] for row in d["bands"]], np.full(n, 0.25))
    for i in (0, 24, 60):
        for j, p in enumerate(d["grid"]["power_levels_kw"]):
            assert grid[i, j] == duration_steps(bands, i, p)
    assert parse_message(out.read_text()).type == "FlexEnvelope"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
