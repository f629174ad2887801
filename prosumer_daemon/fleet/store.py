"""The fleet's results on disk, keyed by building id: ``records/<id>.json`` (one per building,
written atomically: a reader or a resumed run sees the old record or the new one, never half),
``errors/<id>.json`` for a building whose experiment failed, and the table ``results.csv``
(one row per building and controller) streamed as records arrive and rewritten from the records
at the end, so a building is in it at most once whatever happened in between.

Columns of ``results.csv``: ``building``, ``controller``, ``config_hash``, the building's
parameters (``rooms`` … ``hot_water_scale``), the KPIs of ``kpis.json`` (``emission_kg``,
``emission_kg_corrected``, footprint, energies, ``comfort_kh`` summed over rooms and
``comfort_kh_max_room``, ``overheat_kh``, DHW K·h, ``ev_departure_shortfall_kwh`` and
``…_reachable_kwh``, ``ev_departures``, cycles, solve times, ``fallback_cycles``: cycles the
controller did not run itself), the reductions of ``comparison.json`` (vs each baseline, raw
and corrected, vs the stronger one, gap to perfect) and ``wall_s``; per-room comfort and the
fallback counts as JSON text.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from prosumer_daemon.fleet.materialise import write_text_atomic

PARAM_COLUMNS = ("rooms", "size_scale", "insulation_scale", "glazing_scale", "heat_pump_kw_th",
                 "tank_l", "battery_kwh", "battery_kw", "ev", "ev_capacity_kwh", "ev_kw",
                 "pv_kwp", "pv_azimuth_deg", "pv_tilt_deg", "load_scale", "load_shift_h",
                 "hot_water_scale")
KPI_COLUMNS = ("emission_kg", "emission_kg_corrected", "avg_footprint_g_per_kwh", "import_kwh",
               "export_kwh", "pv_kwh", "consumed_kwh", "comfort_kh", "comfort_kh_max_room",
               "overheat_kh", "dhw_violation_kh", "dhw_below_kh", "dhw_above_kh",
               "ev_departure_shortfall_kwh", "ev_departure_shortfall_reachable_kwh",
               "ev_departures", "cycles", "solve_s_median", "solve_s_max", "fallback_cycles")
REDUCTION_COLUMNS = ("reduction_vs_baseline_pct", "reduction_corrected_vs_baseline_pct",
                     "reduction_vs_selfconsumption_pct",
                     "reduction_corrected_vs_selfconsumption_pct", "stronger_baseline",
                     "reduction_vs_stronger_pct", "reduction_corrected_vs_stronger_pct",
                     "gap_to_perfect_pct")
COLUMNS = ("building", "controller", "config_hash", *PARAM_COLUMNS, *KPI_COLUMNS,
           *REDUCTION_COLUMNS, "wall_s", "comfort_kh_rooms", "fallbacks")
#: the source a controller's own cycles are counted under in ``fallbacks``
OWN_SOURCE = {"mpc": "mpc", "perfect": "mpc", "baseline": "baseline",
              "selfconsumption": "selfconsumption"}


def rows_of(record: dict) -> list[dict]:
    """The table rows of one building's record (one per controller)."""
    params = record.get("params", {})
    out = []
    for c, k in record.get("controllers", {}).items():
        row = {"building": record["building"], "controller": c,
               "config_hash": record["config_hash"]}
        row.update({p: params.get(p) for p in PARAM_COLUMNS})
        for key in KPI_COLUMNS:
            row[key] = k.get(key)
        rooms = k.get("comfort_kh") or {}
        row["comfort_kh"] = float(sum(rooms.values())) if rooms else 0.0
        row["comfort_kh_max_room"] = float(max(rooms.values())) if rooms else 0.0
        over = k.get("overheat_kh") or {}
        row["overheat_kh"] = float(sum(over.values())) if over else 0.0
        fb = k.get("fallbacks") or {}
        row["fallback_cycles"] = int(k.get("cycles", 0)) - int(fb.get(OWN_SOURCE.get(c, c), 0))
        row.update({key: record.get("reductions", {}).get(c, {}).get(key)
                    for key in REDUCTION_COLUMNS})
        row["wall_s"] = k.get("wall_s")
        row["comfort_kh_rooms"] = json.dumps(rooms, sort_keys=True)
        row["fallbacks"] = json.dumps(fb, sort_keys=True)
        out.append(row)
    return out


def _csv_text(rows: list[dict], header: bool) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    if header:
        w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()


class Store:
    """``records/``, ``errors/`` and ``results.csv`` under the run folder ``root``."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.records_dir = self.root / "records"
        self.errors_dir = self.root / "errors"
        self.table = self.root / "results.csv"

    def load(self) -> dict[str, dict]:
        """Every readable record by building id (an unreadable one is as good as none: the
        building runs again)."""
        out = {}
        if not self.records_dir.is_dir():
            return out
        for p in sorted(self.records_dir.glob("*.json")):
            try:
                rec = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if isinstance(rec, dict) and rec.get("building") == p.stem:
                out[p.stem] = rec
        return out

    def put(self, record: dict) -> None:
        write_text_atomic(self.records_dir / f"{record['building']}.json",
                          json.dumps(record, indent=1) + "\n")
        (self.errors_dir / f"{record['building']}.json").unlink(missing_ok=True)

    def put_error(self, record: dict) -> None:
        write_text_atomic(self.errors_dir / f"{record['building']}.json",
                          json.dumps(record, indent=1) + "\n")

    def errors(self) -> dict[str, dict]:
        out = {}
        if self.errors_dir.is_dir():
            for p in sorted(self.errors_dir.glob("*.json")):
                try:
                    out[p.stem] = json.loads(p.read_text(encoding="utf-8"))
                except (OSError, ValueError):
                    continue
        return out

    def rewrite_table(self, records: list[dict]) -> None:
        """``results.csv`` from ``records`` (sorted by building), atomically."""
        rows = [r for rec in sorted(records, key=lambda r: r["building"]) for r in rows_of(rec)]
        write_text_atomic(self.table, _csv_text(rows, header=True))

    def append(self, record: dict) -> None:
        """Stream one building's rows to the end of ``results.csv``."""
        new = not self.table.exists()
        with open(self.table, "a", encoding="utf-8") as fh:
            fh.write(_csv_text(rows_of(record), header=new))
            fh.flush()
            os.fsync(fh.fileno())


def read_table(path: Path) -> list[dict]:
    with open(path, encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))
