"""The ``prosumer-daemon`` command line (typer). Thin: parses arguments, calls the composition root
or pure functions, prints. Commands: check-config, plan, bench, envelope, identify, simulate,
dso-emulator."""

from __future__ import annotations

import json
import sys
from datetime import UTC, datetime
from pathlib import Path

import typer

from prosumer_daemon.errors import ProsumerError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Emission-aware, flexible prosumer: supervisory MPC for buildings.")


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            number = version("prosumer-daemon")
        except PackageNotFoundError:  # run from a source tree that is not installed
            from prosumer_daemon import __version__ as number
        typer.echo(f"prosumer-daemon {number}")
        raise typer.Exit()


@app.callback()
def _options(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="print the version and exit"),
) -> None:
    """Emission-aware, flexible prosumer: supervisory MPC for buildings."""


def parse_utc(text: str, field: str = "--at") -> datetime:
    """An ISO time with offset (or Z) → aware UTC datetime; a clear error otherwise."""
    try:
        t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError as err:
        raise typer.BadParameter(f"{field}: {text!r} is not an ISO 8601 time") from err
    if t.tzinfo is None:
        raise typer.BadParameter(f"{field}: {text!r} has no UTC offset (add Z or +01:00)")
    return t.astimezone(UTC)


def parse_flex_request(text: str, tz: str = "Europe/Zurich"):
    """START,END,POWER_KW[,SENT_AT] → ScriptedRequest; clear errors naming the part."""
    from datetime import time as dtime
    from zoneinfo import ZoneInfo

    from prosumer_daemon.simulation.flex_experiment import ScriptedRequest

    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (3, 4):
        raise typer.BadParameter(f"--flex-request {text!r}: expected START,END,POWER_KW[,SENT_AT]")
    start, end = parse_utc(parts[0], "--flex-request START"), parse_utc(parts[1],
                                                                      "--flex-request END")
    try:
        power = float(parts[2])
    except ValueError as err:
        raise typer.BadParameter(f"--flex-request POWER_KW: {parts[2]!r} is not a number") from err
    if end <= start:
        raise typer.BadParameter(f"--flex-request {text!r}: END must be after START")
    if len(parts) == 4:
        sent = parse_utc(parts[3], "--flex-request SENT_AT")
    else:
        local = start.astimezone(ZoneInfo(tz))
        sent = datetime.combine(local.date(), dtime(15, 30), tzinfo=ZoneInfo(tz)).astimezone(UTC)
    return ScriptedRequest(start_utc=start, end_utc=end, power_kw=power, sent_utc=sent)


def _fail(err: Exception) -> None:
    typer.echo(f"error: {err}", err=True)
    raise typer.Exit(code=2)


@app.command("check-config")
def check_config(file: Path = typer.Argument(..., help="site YAML to validate")) -> None:
    """Validate a site configuration file and print every problem found."""
    from prosumer_daemon.config import check_config_main

    raise typer.Exit(code=check_config_main(file))


@app.command()
def plan(
    config: Path = typer.Option(Path("config/site.example.yaml"), help="site YAML"),
    at: str = typer.Option("2021-11-15T12:00:00Z", help="start of the plan (ISO, with offset)"),
    json_out: Path | None = typer.Option(None, "--json", help="write the plan as JSON here"),
    mode: str | None = typer.Option(None, help="milp (HiGHS) or relaxed (Clarabel)"),
    t_room: float | None = typer.Option(None, help="initial room temperature °C (all rooms)"),
    t_dhw: float = typer.Option(50.0, help="initial tank temperature °C"),
    soc_bat: float = typer.Option(50.0, help="initial battery SOC %"),
    soc_ev: float = typer.Option(50.0, help="initial EV SOC %"),
) -> None:
    """Solve one MPC step from the shipped reference scenario (perfect forecasts)."""
    from prosumer_daemon import app as root

    t0 = parse_utc(at)
    try:
        result = root.plan_from_scenario(config, t0, mode=mode, t_room_c=t_room, t_dhw_c=t_dhw,
                                         soc_bat_pct=soc_bat, soc_ev_pct=soc_ev)
    except ProsumerError as err:
        _fail(err)
    typer.echo(root.plan_summary(result))
    if json_out is not None:
        json_out.write_text(json.dumps(result.to_json_dict(), indent=1, allow_nan=False) + "\n")
        typer.echo(f"wrote {json_out}")


@app.command()
def bench(
    config: Path = typer.Option(Path("config/site.example.yaml"), help="site YAML"),
    json_out: Path | None = typer.Option(None, "--json", help="write the figures as JSON here"),
    runs: int = typer.Option(5, min=1, help="timed re-solves per case after one warm-up"),
    at: str = typer.Option("2021-11-15T00:00:00Z", help="first start time"),
) -> None:
    """Benchmark MPC re-solves (3/10/30 rooms, inequidistant/uniform grid, binaries)."""
    from prosumer_daemon import app as root
    from prosumer_daemon.bench import run_benchmark

    try:
        site = root.load_site(config)
    except ProsumerError as err:
        _fail(err)

    def show(c: dict) -> None:
        gap = "" if c["max_mip_gap"] is None else f"  max gap {c['max_mip_gap']:.2%}"
        typer.echo(f"{c['name']:<48} median {c['median_s']:.3f} s  min {c['min_s']:.3f}  "
                   f"max {c['max_s']:.3f}  update {c['update_s']:.3f}  solver {c['solver_s']:.3f}"
                   f"  build {c['build_s']:.3f}  ({c['n_binaries']} binaries){gap}")

    result = run_benchmark(site, parse_utc(at), runs=runs, progress=show)
    if json_out is not None:
        json_out.write_text(json.dumps(result, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")


@app.command()
def envelope(
    config: Path = typer.Option(Path("config/site.example.yaml"), help="site YAML"),
    at: str = typer.Option("2021-11-20T14:30:00Z", help="cycle time (ISO, with offset)"),
    json_out: Path | None = typer.Option(None, "--json", help="write the FlexEnvelope here"),
    png: Path | None = typer.Option(None, help="draw the envelope here (PNG)"),
    site_id: str = typer.Option("site", help="site id in the message"),
) -> None:
    """Compute one flexibility envelope from the shipped scenario."""
    import numpy as np

    from prosumer_daemon import app as root

    t0 = parse_utc(at)
    try:
        env, site = root.envelope_from_scenario(config, t0, site_id=site_id)
    except ProsumerError as err:
        _fail(err)
    m = env.message
    widest = max(range(env.n), key=lambda i: len(env.bands.bands[i]))
    typer.echo(f"envelope {m.envelope_id} from {m.valid_from.isoformat()}: {env.n} × 15 min, "
               f"bounds at 24 h {env.lower_kwh[-1]:.1f} … {env.upper_kwh[-1]:.1f} kWh "
               f"(baseline {env.committed_cum_kwh[-1]:.1f} kWh), power "
               f"{np.min(env.p_min_kw):.1f} … {np.max(env.p_max_kw):.1f} kW, "
               f"longest hold {len(env.bands.bands[widest]) * 0.25:g} h from step {widest}"
               + (", bounds clamped at the baseline" if m.bounds_clamped.clamped else ""))
    if json_out is not None:
        json_out.write_text(m.model_dump_json(indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    if png is not None:
        from prosumer_daemon.flex.figure import write_envelope_png

        write_envelope_png(m, png, site.timezone)
        typer.echo(f"wrote {png}")


@app.command("dso-emulator")
def dso_emulator(
    folder: Path = typer.Option(..., help="the building's file-channel folder (inbox/outbox)"),
    cycles: int = typer.Option(10, min=1, help="how many times to look for a new envelope"),
    interval_s: float = typer.Option(5.0, min=0.0, help="seconds between looks"),
    seed: int = typer.Option(0, help="random requests are seeded"),
    inside_share: float = typer.Option(0.75, min=0.0, max=1.0,
                                       help="share of requests sampled inside the envelope"),
    json_out: Path | None = typer.Option(None, "--json", help="write the ledger here"),
    script: Path | None = typer.Option(None, help="JSON list of requests {window_start, "
                                                  "window_end, power_kw[, tolerance_kw, expect]} "
                                                  "sent with the first envelope"),
) -> None:
    """Emulate the DSO: read published envelopes, send scripted requests or random ones inside
    and outside them, check every answer against what was expected."""
    from prosumer_daemon import app as root

    try:
        report = root.dso_emulator(folder, cycles=cycles, interval_s=interval_s, seed=seed,
                                   inside_share=inside_share, script=script)
    except ProsumerError as err:
        _fail(err)
    typer.echo(f"sent {report['sent']}, answered {report['answered']}, as the envelope "
               f"predicted {report['as_expected']}")
    for r in report["requests"]:
        typer.echo(f"  {r['request_id']}: expected {r['expect']}, got {r['got']}")
    if json_out is not None:
        json_out.write_text(json.dumps(report, indent=1) + "\n")


@app.command()
def identify(
    history: Path = typer.Option(..., help="history table (CSV) on the model step"),
    mapping: Path = typer.Option(..., help="YAML: which column is which signal"),
    out: Path = typer.Option(Path("params.yaml"), help="identified model blocks (YAML)"),
) -> None:
    """Fit room and tank models (prediction-error method, Huber loss, k-step) from history."""
    import yaml

    from prosumer_daemon import app as root

    try:
        doc = root.identify_from_csv(history, mapping)
    except ProsumerError as err:
        _fail(err)
    for r in doc["rooms"]:
        f = r["fit"]
        typer.echo(f"room {r['name']}: a={r['model']['a']:.5f}  {f['k_steps']}-step RMSE "
                   f"{f['rmse_k_step_k']:.3f} K (1-step {f['rmse_1_step_k']:.3f} K, "
                   f"{f['windows']} windows)")
    if "tank" in doc:
        f = doc["tank"]["fit"]
        typer.echo(f"tank: {f['k_steps']}-step RMSE {f['rmse_k_step_k']:.3f} K "
                   f"(1-step {f['rmse_1_step_k']:.3f} K)")
    out.write_text("# identified by prosumer-daemon identify; copy the model blocks into the "
                   "site YAML\n" + yaml.safe_dump(doc, sort_keys=False))
    typer.echo(f"wrote {out}")


@app.command()
def simulate(
    scenario: str = typer.Option("nov-2021", help="shipped scenario name or a scenario YAML"),
    controller: str = typer.Option("mpc", help="mpc, baseline, selfconsumption or perfect"),
    compare: str | None = typer.Option(
        None, help="comma list, e.g. mpc,baseline,selfconsumption,perfect"),
    days: int | None = typer.Option(None, min=1, help="days to simulate (default: scenario's)"),
    start: str | None = typer.Option(None, help="first day (YYYY-MM-DD, local) instead of the "
                                                "scenario's"),
    seed: int | None = typer.Option(None, help="twin and forecast seed"),
    out: Path = typer.Option(Path("sim-output"), help="output folder"),
    flex_request: list[str] = typer.Option(
        [], help="START,END,POWER_KW[,SENT_AT] (ISO times with offset; repeatable); SENT_AT "
                 "defaults to 15:30 local on START's day"),
    dso_random: int = typer.Option(0, min=0, help="the emulated DSO sends this many random "
                                                 "requests (inside/outside the envelope)"),
    dso_boundary: bool = typer.Option(False, help="sample the random requests on the "
                                                  "envelope's edge (soundness measurement)"),
    grid_target: bool | None = typer.Option(None, "--grid-target/--no-grid-target",
                                            help="the battery inverter's grid-target mode "
                                                 "during DSO windows (default: the site's)"),
) -> None:
    """Run the virtual experiment: controllers in closed loop with the digital twin."""
    from datetime import date

    from prosumer_daemon import app as root

    names = tuple(c.strip() for c in (compare or controller).split(",") if c.strip())
    d0 = None
    if start is not None:
        try:
            d0 = date.fromisoformat(start)
        except ValueError as err:
            raise typer.BadParameter(f"--start: {start!r} is not a date (YYYY-MM-DD)") from err
    bars: dict = {}

    def progress(label: str, done: int, total: int) -> None:
        bar = bars.get(label)
        if bar is None:
            bar = bars[label] = typer.progressbar(length=total, label=f"{label:<8}",
                                                  file=sys.stderr)
            bar.__enter__()
        bar.update(done - bar.pos)
        if done >= total:
            bar.__exit__(None, None, None)

    requests = tuple(parse_flex_request(r) for r in flex_request)
    try:
        doc = root.simulate(scenario, names, out, start=d0, days=days, seed=seed,
                            flex_requests=requests, dso_random=dso_random,
                            dso_boundary=dso_boundary, grid_target=grid_target,
                            progress=progress)
    except (ProsumerError, ValueError) as err:
        _fail(err)
    typer.echo(root.comparison_table(doc))
    typer.echo(f"wrote {out}")


@app.command()
def demo(
    days: float = typer.Option(1.0, min=0.01, help="simulated days (96 cycles per day)"),
    out: Path = typer.Option(Path("demo-output"), help="output folder"),
    cycles: int | None = typer.Option(None, min=1, help="run this many cycles instead of --days"),
    seed: int | None = typer.Option(None, help="twin and forecast seed"),
    openadr3_vtn: str | None = typer.Option(
        None, "--openadr3-vtn", help="also act as an OpenADR 3.1.0 VEN of this VTN (base URL)"),
    openadr3_client_id: str | None = typer.Option(
        None, "--openadr3-client-id", help="the VEN's OAuth2 client id at that VTN"),
    openadr3_secret_file: Path | None = typer.Option(
        None, "--openadr3-secret-file", help="file holding the VEN's client secret"),
    openadr3_program: str = typer.Option(
        "prosumer-demo", "--openadr3-program", help="the VTN program (programName) to join"),
) -> None:
    """The daemon end to end on embedded defaults: digital twin, simulated PLC (OPC UA) and
    inverter (Modbus TCP) on 127.0.0.1, a SQLite historian, the real cycle in simulated time.
    With --openadr3-*: the DSO's events from that VTN as requests, reports to it (README:
    "Connecting a DSO over OpenADR 3")."""
    import asyncio

    from prosumer_daemon import app as root

    given = [openadr3_vtn, openadr3_client_id, openadr3_secret_file]
    if any(v is not None for v in given) and not all(v is not None for v in given):
        _fail(ValueError("--openadr3-vtn, --openadr3-client-id and --openadr3-secret-file go "
                         "together"))
    oadr = None if openadr3_vtn is None else {
        "vtn_url": openadr3_vtn, "client_id": openadr3_client_id,
        "secret_file": openadr3_secret_file, "program": openadr3_program}
    try:
        doc = asyncio.run(root.run_demo(out, days, cycles=cycles, seed=seed, echo=typer.echo,
                                        progress=lambda text: typer.echo(text, err=True),
                                        openadr3=oadr))
    except (ProsumerError, ValueError) as err:
        _fail(err)
    typer.echo(root.comparison_table(doc))
    k = doc["kpis"]
    typer.echo(f"{k['cycles']} cycles in {k['wall_s']:.1f} s; fallbacks {k['fallbacks']}; "
               f"{k['audit_records']} audit records; {k['envelopes']} envelopes")
    if "openadr3" in k:
        sent = k["openadr3"]["reports_sent"]
        typer.echo("OpenADR 3 reports sent: " + ", ".join(f"{n} {kind}" for kind, n in
                                                          sorted(sent.items())))
    typer.echo(f"wrote {out}")


@app.command()
def chaos(
    cycles: int = typer.Option(2000, min=1, help="accelerated cycles (≈ 0.35 s each)"),
    seed: int = typer.Option(0, help="fault schedule and twin seed (reproducible)"),
    json_out: Path | None = typer.Option(None, "--json", help="write the figures as JSON here"),
    out: Path = typer.Option(Path("chaos-output"), help="output folder (audit, historian, logs)"),
    history_days: int = typer.Option(1, min=1, help="days of twin history for identification"),
) -> None:
    """Soak: the demo daemon against the twin with seeded random faults (PLC kill, inverter
    freeze, network latency/reset/refuse, historian down/slow and signal faults, solver
    failure/time-out, audit disk full/read-only, clock jump, daemon killed mid write batch)."""
    import asyncio

    from prosumer_daemon import app as root

    try:
        m = asyncio.run(root.run_chaos(out, cycles, seed, history_days=history_days,
                                       echo=lambda s: typer.echo(s, err=True)))
    except (ProsumerError, ValueError) as err:
        _fail(err)
    typer.echo(f"{m['cycles']} cycles in {m['wall_s']:.0f} s: crashes {m['crashes']}, unsafe "
               f"setpoints {m['unsafe_setpoints']}, undecided {m['undecided_cycles']}, audit "
               f"rows lost {m['audit_rows_lost']} (+{m['audit_rows_not_written_storage_fault']} "
               f"not written during storage faults), killed mid batch {m['killed_mid_write']} "
               f"({m['interrupted_unflagged']} unflagged), memory growth "
               f"{m['memory_growth_mb']} MB, trend {m['memory_mb_per_30_days']} MB per 30 days")
    typer.echo(f"fallbacks {m['fallbacks']}")
    typer.echo(f"recovery_s {m['recovery_s']}")
    typer.echo(f"faults {m['faults_injected']}")
    if json_out is not None:
        json_out.write_text(json.dumps(m, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    bad = m["crashes"] + m["unsafe_setpoints"] + m["undecided_cycles"] + m["audit_rows_lost"]
    raise typer.Exit(code=1 if bad else 0)


@app.command()
def once(
    config: Path = typer.Option(..., help="daemon YAML (see deploy/daemon.example.yaml)"),
    dry_run: bool = typer.Option(False, "--dry-run", help="write nothing: print what it would"),
    at: str | None = typer.Option(None, help="cycle time (ISO, with offset); default now"),
) -> None:
    """Run one cycle now and print what it wrote and read back (or, with --dry-run, check
    every device read-only and print what it would write). Exit 1 when a device check failed,
    (not dry) a write was refused, or (dry) the cycle would release to the PLCs' local control
    (e.g. the plant state is unknown: nothing measured)."""
    from prosumer_daemon import app as root
    from prosumer_daemon.preflight import is_problem

    try:
        res, rows = root.once(config, dry_run=dry_run, at=parse_utc(at) if at else None)
    except ProsumerError as err:
        _fail(err)
    typer.echo(root.once_summary(res, rows))
    if any(is_problem(r) for r in rows) or (not dry_run and not res.writes_ok) or (
            dry_run and res.level == "release"):
        raise typer.Exit(code=1)


@app.command()
def check(
    config: Path = typer.Option(..., help="daemon YAML (see deploy/daemon.example.yaml)"),
    files_only: bool = typer.Option(False, "--files-only",
                                    help="validate the configuration files only: no historian, "
                                         "no devices"),
) -> None:
    """Pre-flight, read-only: validate every file, read the historian, connect to every device
    and verify every mapped point; print one table; exit 1 on any problem."""
    from prosumer_daemon.preflight import is_problem, preflight, table

    rows = preflight(config, files_only=files_only)
    typer.echo(table(rows))
    raise typer.Exit(code=1 if any(is_problem(r) for r in rows) else 0)


@app.command()
def run(
    config: Path = typer.Option(..., help="daemon YAML (see deploy/daemon.example.yaml)"),
    cycles: int | None = typer.Option(None, min=1, help="stop after this many cycles"),
) -> None:
    """The service: a cycle at :00/:15/:30/:45 UTC (systemd Type=notify, watchdog)."""
    from prosumer_daemon import app as root

    try:
        root.serve(config, cycles=cycles)
    except ProsumerError as err:
        _fail(err)


@app.command()
def forecast(
    config: Path = typer.Option(..., help="daemon YAML with a forecasts: section"),
    json_out: Path | None = typer.Option(None, "--json", help="write every series here"),
    png: Path | None = typer.Option(None, help="draw the series here (PNG)"),
) -> None:
    """Fetch once from every configured forecast source and print a short table per source
    (issue time, horizon, first values, state). Exit 1 when a source failed."""
    from prosumer_daemon.app import forecast_cmd

    try:
        results = forecast_cmd.fetch_once(config)
    except ProsumerError as err:
        _fail(err)
    typer.echo(forecast_cmd.report(results))
    if json_out is not None:
        forecast_cmd.to_json(results, json_out)
        typer.echo(f"wrote {json_out}")
    if png is not None:
        forecast_cmd.write_png(results, png)
        typer.echo(f"wrote {png}")
    if any(r.state != "ok" for r in results):
        raise typer.Exit(code=1)


@app.command("forecast-skill")
def forecast_skill(
    config: Path = typer.Option(..., help="daemon YAML with forecasts.archive"),
    since: str = typer.Option(..., help="first valid time to score (ISO, with offset)"),
    until: str | None = typer.Option(None, help="end of the window (ISO); default now"),
    lead_step_h: float = typer.Option(1.0, min=0.25, help="width of a lead-time bin [h]"),
    json_out: Path | None = typer.Option(None, "--json", help="write the scores here"),
) -> None:
    """MAE/RMSE/bias of the archived forecasts per source, quantity and lead time against
    the measured values (historian weather, recorded carbon intensity)."""
    from prosumer_daemon.app import forecast_cmd

    t_since = parse_utc(since, "--since")
    t_until = parse_utc(until, "--until") if until else None
    try:
        rows = forecast_cmd.skill(config, t_since, t_until, lead_step_h)
    except ProsumerError as err:
        _fail(err)
    typer.echo(forecast_cmd.skill_table(rows))
    if json_out is not None:
        json_out.write_text(json.dumps({"since": since, "scores": rows}, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")


@app.command()
def fleet(
    spec: Path = typer.Option(..., help="fleet YAML (see config/fleet.example.yaml)"),
    out: Path = typer.Option(Path("fleet-output"), help="output folder (a rerun resumes it)"),
    scheduler: str | None = typer.Option(None, help="address of a running Dask scheduler, "
                                                    "e.g. tcp://10.0.0.5:8786 (default: a "
                                                    "LocalCluster)"),
    workers: int = typer.Option(2, min=1, help="LocalCluster worker processes"),
    days: int | None = typer.Option(None, min=1, help="days per building (default: the spec's)"),
    compare: str | None = typer.Option(None, help="controllers, comma list (default: the "
                                                  "spec's), e.g. mpc,baseline"),
) -> None:
    """Many buildings' virtual experiments on Dask, the aggregate envelope and a report."""
    from prosumer_daemon.app import fleet_cmd
    from prosumer_daemon.fleet.runner import ProgressBar

    names = (tuple(c.strip() for c in compare.split(",") if c.strip()) if compare else None)
    try:
        run, parts = fleet_cmd.fleet(spec, out, scheduler=scheduler, workers=workers, days=days,
                                     controllers=names, progress=ProgressBar(sys.stderr))
    except (ProsumerError, ValueError, OSError) as err:
        _fail(err)
    for line in fleet_cmd.summary_lines(run, parts):
        typer.echo(line)
    if run.failed:
        raise typer.Exit(code=1)


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
