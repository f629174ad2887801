"""Honest commands (issue 15 item 4): ``--version``; the shipped ``deploy/daemon.example.yaml``
valid as shipped; production commands refuse an implicit or empty historian; ``once --dry-run``
exits non-zero when the plant state is unknown and names that cause first."""

from __future__ import annotations

import asyncio
import sqlite3
from pathlib import Path

import pytest
import structlog
from typer.testing import CliRunner

from prosumer_daemon.cli import app
from prosumer_daemon.preflight import historian_url_problem
from prosumer_daemon.runtime.daemon_config import load_daemon_config

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "deploy" / "daemon.example.yaml"
URL_VARS = ("PROSUMER_HISTORIAN_URL", "PROSUMER_HISTORIAN_PASSWORD",
            "PROSUMER_HISTORIAN_CREDENTIALS")


@pytest.fixture(autouse=True)
def _reset_logging():
    yield
    structlog.reset_defaults()


def cli(*args: str):
    return CliRunner().invoke(app, list(args))


def test_version():
    out = cli("--version")
    assert out.exit_code == 0 and out.stdout.strip() == "prosumer-daemon 0.1.0"


def test_the_shipped_daemon_config_passes_check_as_shipped():
    out = cli("check", "--config", str(EXAMPLE), "--files-only")
    assert out.exit_code == 0, out.output
    lines = out.stdout.splitlines()
    ok = [ln for ln in lines if ln.startswith("file ") and ln.rstrip().endswith("  ok")]
    assert len(ok) == 5, lines  # daemon config, site, historian mapping, two point maps
    assert lines[-1] == "all checks passed"
    cfg = load_daemon_config(EXAMPLE)  # it names files that ship next to it
    assert all(p.exists() for p in (cfg.site, cfg.historian, *cfg.points))


def test_a_config_with_forecast_services_only_passes_check(tmp_path):
    """No ``forecast_table`` (weather and carbon from the services): ``check`` has no table
    to look at and must not stumble over the missing one."""
    text = EXAMPLE.read_text().replace(
        "forecast_table: /var/lib/prosumer-daemon/forecasts.csv",
        "forecasts:\n  weather: {source: open-meteo, latitude: 47.4, longitude: 8.61}\n"
        "  carbon: {source: electricity-maps, zone: CH, token_file: " + str(tmp_path / "tok")
        + "}")
    assert "forecasts:" in text
    (tmp_path / "tok").write_text("secret\n")
    for name in ("site.yaml", "historian.yaml", "points"):
        (tmp_path / name).symlink_to(EXAMPLE.parent / name)
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text(text)
    out = cli("check", "--config", str(cfg), "--files-only")
    assert out.exit_code == 0, out.output
    assert "forecast_table" not in out.stdout


@pytest.mark.parametrize("command", ["run", "once"])
def test_production_commands_refuse_without_a_historian_url(tmp_path, monkeypatch, command):
    for var in URL_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)
    out = cli(command, "--config", str(EXAMPLE))
    assert out.exit_code == 2, out.output
    assert "no historian URL: set $PROSUMER_HISTORIAN_URL" in out.output
    assert "the embedded SQLite historian is for `prosumer-daemon demo` only" in out.output
    assert list(tmp_path.iterdir()) == []  # no empty SQLite file in the working directory


def test_a_sqlite_historian_must_exist_and_be_absolute(tmp_path, monkeypatch):
    cfg = load_daemon_config(EXAMPLE)
    missing = tmp_path / "historian.sqlite"
    env = {"PROSUMER_HISTORIAN_URL": f"sqlite:///{missing}"}
    assert f"the historian database {missing} does not exist" in historian_url_problem(cfg, env)
    assert not missing.exists()
    assert "relative SQLite file" in historian_url_problem(
        cfg, {"PROSUMER_HISTORIAN_URL": "sqlite:///historian.db"})
    assert "in-memory" in historian_url_problem(cfg, {"PROSUMER_HISTORIAN_URL": "sqlite://"})
    sqlite3.connect(missing).close()
    assert historian_url_problem(cfg, env) == ""
    assert historian_url_problem(
        cfg, {"PROSUMER_HISTORIAN_URL": "postgresql+psycopg://prosumer@db:5432/h"}) == ""
    monkeypatch.setenv("PROSUMER_HISTORIAN_URL", f"sqlite:///{tmp_path / 'nope.sqlite'}")
    out = cli("once", "--config", str(EXAMPLE), "--dry-run")
    assert out.exit_code == 2 and "nope.sqlite does not exist" in out.output


@pytest.mark.slow  # the simulated PLC and inverter
def test_once_dry_run_with_nothing_measured_fails_naming_the_cause(tmp_path, monkeypatch):
    from tests.integration.test_run_service import Service, run

    svc = Service(tmp_path, monkeypatch)
    with sqlite3.connect(tmp_path / "historian.sqlite") as db:  # nothing measured
        tables = db.execute("select name from sqlite_master where type='table'").fetchall()
        for (table,) in tables:
            db.execute(f"delete from {table}")

    async def body(stack):
        await svc.start(stack)
        return await asyncio.to_thread(cli, "once", "--config", str(svc.config), "--dry-run")

    out = run(body)
    assert out.exit_code == 1, out.output
    first = next(ln for ln in out.stdout.splitlines() if ln.startswith("cycle test-site-"))
    assert first.split(": level ", 1)[1].startswith(
        "release (no plant state: no signal measured yet (none of the 7 state signals in the "
        "historian); neither MPC nor rules ran; no valid previous plan)"), first
    assert "rule-based controller failed" not in out.stdout
    assert svc.plc.write_counts == {} and svc.inv.write_counts == {}
