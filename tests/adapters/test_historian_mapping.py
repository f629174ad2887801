"""The historian mapping YAML and the connection settings: validation with paths and values,
units, durations, and secrets (never accepted from YAML, never shown in errors or reprs)."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import pytest
import sqlalchemy as sa

from adapters.historian_sql import SqlAuditStore, SqlHistorian, StorageError, make_engine
from adapters.historian_sql.connection import resolve_url, storage_error
from adapters.historian_sql.mapping import load_mapping, parse_duration, parse_mapping
from prosumer_daemon.errors import ConfigError
from tests.support import sql as sql_fixtures
from tests.support.sql import NOW, mapping_dict

# fixtures shared with the other SQL adapter tests (tests.support.sql)
mapping = sql_fixtures.mapping

ROOT = Path(__file__).resolve().parents[2]
SECRET = "s3cr3t-Pa55word"


def test_example_maps_every_controller_signal():
    m = load_mapping(ROOT / "config/historian.example.yaml")
    assert set(m.signals) == {
        "t_room_c.272", "t_room_c.273", "t_room_c.274", "t_dhw_c", "soc_bat_pct", "soc_ev_pct",
        "ev_connected", "p_pv_kw", "p_grid_kw", "p_fix_kw", "dhw_draw_l", "t_amb_c",
        "ghi_w_per_m2"}
    a, b = m.signals["p_pv_kw"].factor_offset("p_pv_kw")
    assert a * 2500 + b == pytest.approx(-2.5)  # +2500 W from the inverter → −2.5 kW
    assert m.audit.retention_days == 400


@pytest.mark.parametrize("text, seconds", [(900, 900), ("90s", 90), ("15min", 900),
                                           ("2h", 7200), ("1d", 86400), ("1.5h", 5400)])
def test_durations(text, seconds):
    assert parse_duration(text) == timedelta(seconds=seconds)


@pytest.mark.parametrize("bad", [0, -5, "soon", "15 parsecs", True])
def test_bad_durations(bad):
    with pytest.raises(ValueError):
        parse_duration(bad)


def test_every_problem_is_reported_with_path_and_value():
    data = mapping_dict()
    data["signals"]["t_dhw_c"]["max_agee"] = "30min"
    data["signals"]["t_room_c.272"]["min"] = 50  # > max 40
    data["signals"]["p_pv_kw"]["unit"] = "hp"
    data["signals"]["ghi_w_per_m2"]["table"] = "nowhere"
    data["tables"]["meas"]["layout"] = "tall"
    with pytest.raises(ConfigError) as info:
        parse_mapping(data, "site.yaml")
    where = dict(info.value.problems)
    assert where["signals.t_dhw_c.max_agee"].startswith("unknown key")
    assert "min 50.0 > max 40.0" in where["signals.t_room_c.272"]
    assert "'tall'" in where["tables.meas.layout"]
    assert str(info.value).startswith("site.yaml: 3 problems")  # cross-checks run after
    data["tables"]["meas"]["layout"] = "long"
    del data["signals"]["t_dhw_c"]["max_agee"]
    data["signals"]["t_room_c.272"]["min"] = 5
    with pytest.raises(ConfigError) as info:
        parse_mapping(data)
    where = dict(info.value.problems)
    assert where["signals.p_pv_kw.unit"] == "unknown unit for kW; allowed: kW, W, MW (got 'hp')"
    assert where["signals.ghi_w_per_m2.table"] == (
        "unknown table; defined: meas, weather (got 'nowhere')")


def test_layout_needs_tag_or_column():
    data = mapping_dict()
    data["signals"]["t_amb_c"] = {"table": "weather", "tag": "T", "max_age": 60}
    with pytest.raises(ConfigError, match="wide: give column, not tag"):
        parse_mapping(data)


def test_a_url_with_a_password_in_yaml_is_rejected_without_echoing_it(tmp_path):
    data = mapping_dict()
    data["connection"] = {"url": f"postgresql+psycopg://prosumer:{SECRET}@db/historian"}
    data["audit"] = {"url": f"postgresql://a:{SECRET}@db/audit"}
    with pytest.raises(ConfigError) as info:
        parse_mapping(data)
    assert SECRET not in str(info.value) and SECRET not in repr(info.value)
    assert SECRET not in repr(info.value.problems)
    assert "connection.url" in dict(info.value.problems)
    assert "password" in str(info.value)
    path = tmp_path / "h.yaml"
    path.write_text(f"tables: {{}}\nsignals: {{}}\nconnection: {{url: 'mssql://u:{SECRET}@x'}}\n")
    with pytest.raises(ConfigError) as info:
        load_mapping(path)
    assert SECRET not in str(info.value)


def test_url_and_password_come_from_the_environment(tmp_path):
    env = {"PROSUMER_HISTORIAN_URL": "postgresql+psycopg://prosumer@db:5432/historian",
           "PROSUMER_HISTORIAN_PASSWORD": SECRET}
    url = resolve_url("sqlite:///fallback.db", env)
    assert url.password == SECRET and url.host == "db"
    assert SECRET not in repr(url)
    cred = tmp_path / "historian-password"
    cred.write_text(SECRET + "\n")
    url = resolve_url(None, {"PROSUMER_HISTORIAN_URL": env["PROSUMER_HISTORIAN_URL"],
                             "PROSUMER_HISTORIAN_CREDENTIALS": str(cred)})
    assert url.password == SECRET
    assert resolve_url("sqlite:///fallback.db", {}).database == "fallback.db"
    with pytest.raises(ConfigError, match="not both"):
        resolve_url(None, {**env, "PROSUMER_HISTORIAN_CREDENTIALS": str(cred)})
    with pytest.raises(ConfigError, match="already has a password"):
        resolve_url(None, {"PROSUMER_HISTORIAN_URL": f"postgresql://u:{SECRET}@db/x",
                           "PROSUMER_HISTORIAN_PASSWORD": "other"})
    with pytest.raises(ConfigError, match=r"set \$PROSUMER_HISTORIAN_URL"):
        resolve_url(None, {})
    with pytest.raises(ConfigError) as info:
        resolve_url(None, {"PROSUMER_HISTORIAN_URL": str(cred),
                           "PROSUMER_HISTORIAN_CREDENTIALS": str(tmp_path / "missing")})
    assert SECRET not in str(info.value)


def test_password_never_in_reprs_or_connection_errors(mapping):
    # nothing listens on port 9: the connect fails and the message must not carry the password
    engine = make_engine(f"postgresql+psycopg://prosumer:{SECRET}@127.0.0.1:9/historian",
                         connect_timeout_s=1)
    hist = SqlHistorian(engine, mapping)
    assert SECRET not in repr(hist) and SECRET not in repr(engine)
    got = hist.latest(["t_dhw_c"], NOW)
    assert got["t_dhw_c"].problem.startswith("historian unavailable")
    assert SECRET not in got["t_dhw_c"].problem
    with pytest.raises(StorageError) as info:
        hist.history("t_dhw_c", NOW, NOW + timedelta(hours=1))
    assert info.value.kind == "unavailable"
    for text in (str(info.value), repr(info.value), repr(info.value.__cause__)):
        assert SECRET not in text
    with pytest.raises(StorageError) as info:
        SqlAuditStore(engine)
    assert SECRET not in str(info.value) and SECRET not in repr(info.value)


def test_storage_error_redacts_secrets_inside_driver_messages():
    engine = make_engine(f"postgresql+psycopg://prosumer:{SECRET}@127.0.0.1:9/x")
    err = sa.exc.OperationalError("SELECT 1", None,
                                  Exception(f"failed for postgresql://prosumer:{SECRET}@h/x "
                                            f"and {SECRET}"))
    out = storage_error(err, "probe", engine)
    assert SECRET not in str(out) and "***" in str(out)
