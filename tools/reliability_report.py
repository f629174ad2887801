"""Regenerate RELIABILITY.md's soak figures (issue 6).

Usage: python tools/reliability_report.py [--cycles 2000] [--seed 0] [--from-json FILE]
                                          [--check-only] [--doc RELIABILITY.md]

1. Checks the hand-written fault matrix: every ``tests/…py::test_name`` it names must exist (the
   file, and a ``def test_name`` / ``async def test_name`` in it); exit 1 listing the missing ones.
2. Runs the soak (``prosumer-daemon chaos``: ``app.run_chaos``), or reads a soak JSON written
   earlier with ``--json`` (``--from-json``), and rewrites the section between
   ``<!-- figures:start -->`` and ``<!-- figures:end -->``. Exit 1 when a goal is missed (the
   figures are written anyway).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import sys
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- figures:start -->", "<!-- figures:end -->"
MATRIX_START, MATRIX_END = "<!-- matrix:start -->", "<!-- matrix:end -->"
REF = re.compile(r"(tests/[\w/]+\.py)::(test_\w+)")


def missing_tests(doc: str, root: Path = ROOT) -> list[str]:
    """The matrix's test references that do not exist under ``root``."""
    try:
        matrix = doc.split(MATRIX_START, 1)[1].split(MATRIX_END, 1)[0]
    except IndexError:
        return [f"no {MATRIX_START} … {MATRIX_END} section"]
    refs = REF.findall(matrix)
    if not refs:
        return ["the matrix names no test"]
    out = []
    for path, name in refs:
        f = root / path
        if not f.is_file():
            out.append(f"{path}::{name} (no such file)")
        elif not re.search(rf"^\s*(async\s+)?def {name}\(", f.read_text(encoding="utf-8"),
                           re.MULTILINE):
            out.append(f"{path}::{name} (no such test)")
    return out


def figures_md(m: dict, command: str) -> str:
    goal = lambda v: "✅" if v == 0 else "❌"  # noqa: E731
    rows = [
        f"Generated {datetime.now(UTC):%Y-%m-%d %H:%M} UTC by `{command}` "
        f"(seed {m['seed']}, {m['cycles']} cycles, {m['wall_s']:.0f} s wall).",
        "",
        "| figure | value | goal |",
        "|---|---|---|",
        f"| crashes (exceptions escaping a cycle) | {m['crashes']} | 0 {goal(m['crashes'])} |",
        f"| unsafe setpoints (written outside the point map's min/max) | "
        f"{m['unsafe_setpoints']} | 0 {goal(m['unsafe_setpoints'])} |",
        f"| undecided cycles (no fallback level, or raised) | {m['undecided_cycles']} | "
        f"0 {goal(m['undecided_cycles'])} |",
        f"| audit rows lost | {m['audit_rows_lost']} | 0 {goal(m['audit_rows_lost'])} |",
        f"| audit appends refused (injected disk full / read-only) | "
        f"{m.get('audit_appends_refused', '—')} | — |",
        f"| … of these, rows stored late (backlog re-appended) | "
        f"{m.get('audit_rows_stored_late', '—')} | all |",
        f"| … rows never written | {m['audit_rows_not_written_storage_fault']} | 0 |",
        f"| processes killed mid write batch (PLC written, inverter not) | "
        f"{m.get('killed_mid_write', '—')} | — |",
        f"| … interrupted batches not flagged by the next process | "
        f"{m.get('interrupted_unflagged', '—')} | 0 {goal(m.get('interrupted_unflagged', 0))} |",
        f"| memory trend (RSS, least-squares slope, cycle "
        f"{m.get('memory_slope_from_cycle', '—')} → end) | "
        f"{m.get('memory_slope_kb_per_cycle', float('nan')):+.2f} KB/cycle = "
        f"{m.get('memory_mb_per_30_days', float('nan')):+.1f} MB per 30 days | ≤ 10 MB per 30 days "
        f"{'✅' if abs(m.get('memory_mb_per_30_days', 1e9)) <= 10 else '❌ (see Findings)'} |",
        f"| memory growth incl. warm-up (RSS, cycle {m['memory_from_cycle']} → end) | "
        f"{m['memory_growth_mb']:+.1f} MB "
        f"({m['rss_mb_start']} → {m['rss_mb_end']} MB, peak {m.get('rss_mb_peak', '—')} MB) | — |",
        f"| point writes refused by a device (as the daemon recorded them) | "
        f"{m.get('refused_point_writes', 0)} | — |",
        f"| writes the simulated devices refused (injected `device_refuses_point`) | "
        f"{m.get('device_refusals', '—')} | — |",
        f"| … cycles in which a device took a heartbeat while a setpoint of the same cycle "
        f"was refused | {m.get('heartbeat_with_refused_setpoint', '—')} | 0 "
        f"{goal(m.get('heartbeat_with_refused_setpoint', 0))} |",
        "",
        "Fallbacks by level (cycles): " + ", ".join(f"{k} {v}" for k, v in
                                                    m["fallbacks"].items()) + ".",
        "",
        "| fault class | injected | max recovery to `mpc` [s] | max recovery to healthy [s] |",
        "|---|---|---|---|",
    ]
    for kind, n in m["faults_injected"].items():
        rec = m["recovery_s"].get(kind)
        hl = m.get("recovery_healthy_s", {}).get(kind)
        rows.append(f"| {kind} | {n} | {'—' if rec is None else f'{rec:g}'} | "
                    f"{'—' if hl is None else f'{hl:g}'} |")
    if m.get("unrecovered_faults"):
        rows += ["", f"Not recovered before the run ended: {m['unrecovered_faults']}."]
    for key in ("crash_details", "unsafe_details", "audit_rows_lost_cycles",
                "interrupted_unflagged_cycles"):
        if m.get(key):
            rows += ["", f"{key}: " + "; ".join(map(str, m[key]))]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--from-json", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("chaos-output"))
    ap.add_argument("--doc", type=Path, default=ROOT / "RELIABILITY.md")
    ap.add_argument("--check-only", action="store_true", help="only check the matrix")
    a = ap.parse_args(argv)
    doc = a.doc.read_text(encoding="utf-8")
    missing = missing_tests(doc)
    if missing:
        print("RELIABILITY.md names tests that do not exist:", *missing, sep="\n  ")
        return 1
    print("fault matrix: every named test exists")
    if a.check_only:
        return 0
    if a.from_json is not None:
        m = json.loads(a.from_json.read_text())
        command = f"prosumer-daemon chaos --cycles {m['cycles']} --seed {m['seed']}"
    else:
        sys.path.insert(0, str(ROOT))
        from prosumer_daemon import app as root

        m = asyncio.run(root.run_chaos(a.out, a.cycles, a.seed, echo=print))
        (a.out / "soak.json").write_text(json.dumps(m, indent=1) + "\n")
        command = "python tools/reliability_report.py" + (
            f" --cycles {a.cycles}" if a.cycles != 2000 else "") + (
            f" --seed {a.seed}" if a.seed else "")
    if START not in doc or END not in doc:
        print(f"{a.doc}: no {START} … {END} section")
        return 1
    head, rest = doc.split(START, 1)
    tail = rest.split(END, 1)[1]
    a.doc.write_text(f"{head}{START}\n{figures_md(m, command)}\n{END}{tail}", encoding="utf-8")
    print(f"rewrote the figures in {a.doc}")
    bad = (m["crashes"] + m["unsafe_setpoints"] + m["undecided_cycles"] + m["audit_rows_lost"]
           + m.get("interrupted_unflagged", 0) + m.get("heartbeat_with_refused_setpoint", 0)
           + (abs(m.get("memory_mb_per_30_days", 0)) > 10))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
