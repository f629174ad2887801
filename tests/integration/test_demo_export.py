"""``demo --cycles 26``, a run that net-exports (the EV covers the night's load and a little
more): the summary prints without a crash, with the storage-corrected emission filled and no
empty comparison columns; progress is shown while the twin history is built; the figures
include the envelope, lined up with its energy panel; the grid totals are kpis.json's."""

from __future__ import annotations

import asyncio
import json

import pandas as pd
import pytest

from prosumer_daemon import app as root
from prosumer_daemon.flex.figure import envelope_figure
from prosumer_daemon.flex.messages import FlexEnvelope
from prosumer_daemon.simulation.kpis import grid_totals

pytestmark = pytest.mark.slow  # the demo daemon against the real simulated servers


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-export")
    lines: list[str] = []
    doc = asyncio.run(root.run_demo(out, cycles=26, history_days=1, echo=lines.append,
                                    progress=lines.append))
    return out, lines, doc


def test_a_net_exporting_run_prints_its_summary(demo):
    _, _, doc = demo
    k = doc["kpis"]
    assert k["consumed_kwh"] <= 0 and k["avg_footprint_g_per_kwh"] is None, (
        "this run must net-export to exercise the missing footprint; pick another", k)
    table = root.comparison_table(doc)  # what `demo` prints after its work
    head, row, note = table.splitlines()
    assert "vs baseline" not in head and "vs perfect" not in head and "corr." not in head
    assert row.split()[:2] == ["mpc", "(demo)"] and "n/a" in row
    assert f"{k['emission_kg_corrected']:.2f}" in row  # the corrected emission is filled
    assert note.startswith("(footprint n/a: the run net-exported")


def test_progress_is_shown_while_the_history_is_built(demo):
    _, lines, _ = demo
    first_cycle = next(i for i, ln in enumerate(lines) if ln.startswith("2021-11-14 23:00Z"))
    before = lines[:first_cycle]
    assert before[0].startswith("building 1 days of twin history")
    pct = [ln for ln in before if ln.startswith("twin history under the rule-based")]
    assert len(pct) == 11 and "100 % of 1 days" in pct[-1]  # 0, 10, …, 100 %
    assert before[-1].startswith("history and identification done")
    assert len(lines) - first_cycle == 26


def test_figures_include_the_envelope_lined_up(demo):
    out, _, _ = demo
    names = {p.name for p in out.glob("*.png")}
    assert names >= {"rooms.png", "dhw.png", "storage.png", "grid.png", "envelope.png"}
    env = FlexEnvelope.model_validate_json((out / "envelope-latest.json").read_text())
    fig = envelope_figure(env)
    fig.canvas.draw()
    heat, energy = fig.axes[0], fig.axes[1]
    a, b = heat.get_window_extent(), energy.get_window_extent()
    assert (a.x0, a.x1) == pytest.approx((b.x0, b.x1), abs=0.5)  # same time axis, same width
    assert heat.get_xlim() == energy.get_xlim()
    for ax in (heat, energy):  # both panels carry time labels
        assert [t.get_text() for t in ax.get_xticklabels() if t.get_text()]


def test_grid_totals_are_those_of_kpis_json(demo):
    out, _, _ = demo
    k = json.loads((out / "kpis.json").read_text())
    tot = grid_totals(pd.read_csv(out / "timeseries.csv"), 0.25)
    for key in ("import_kwh", "export_kwh", "emission_kg"):
        assert tot[key] == pytest.approx(k[key], rel=1e-9), key
