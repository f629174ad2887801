"""``dso_openadr3`` in daemon.yaml: validated with errors naming the field, paths resolved like
``dso_http``'s token file, and the VEN channel built from it (``app.wiring.ven_channel_for``)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from prosumer_daemon.app.wiring import dso_channels, ven_channel_for
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.runtime.daemon_config import load_daemon_config

BLOCK = {"vtn_url": "https://vtn.example/openadr3/3.1.0", "client_id": "building-1",
         "client_secret_file": "${CREDENTIALS_DIRECTORY}/openadr3-secret",
         "program": "flex-north", "ven_name": "building-1", "resource_name": "grid"}


def _write(tmp_path: Path, block: dict | None, **top) -> Path:
    doc = {"site": "site.yaml", "historian": "historian.yaml", "points": ["plc.yaml"],
           "forecast_table": "forecasts.csv", **top}
    if block is not None:
        doc["dso_openadr3"] = block
    path = tmp_path / "daemon.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def test_the_block_resolves_the_secret_and_the_state_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path / "creds"))
    cfg = load_daemon_config(_write(tmp_path, BLOCK, flex_state="state/flex.json"))
    o = cfg.dso_openadr3
    assert o.client_secret_file == str(tmp_path / "creds" / "openadr3-secret")
    assert o.state_dir == str(tmp_path / "state" / "openadr3")
    assert (o.poll_s, o.request_payload_types) == (60.0, {
        "IMPORT_CAPACITY_LIMIT": "IMPORT_LIMIT", "EXPORT_CAPACITY_LIMIT": "EXPORT_LIMIT"})
    assert load_daemon_config(_write(tmp_path, None)).dso_openadr3 is None


@pytest.mark.parametrize(("change", "where", "words"), [
    ({"vtn_url": "vtn.example"}, "dso_openadr3.vtn_url", "pattern"),
    ({"poll_s": 0}, "dso_openadr3.poll_s", "greater than or equal"),
    ({"request_payload_types": {"X": "TARGET"}}, "dso_openadr3.request_payload_types.X",
     "POWER"),
    ({"client_secret": "inline"}, "dso_openadr3.client_secret", "unknown key"),
    ({"program": ""}, "dso_openadr3.program", "at least 1"),
    ({"callback": {"port": 8790}}, "dso_openadr3.callback.url", "required"),
])
def test_bad_values_are_named(tmp_path, monkeypatch, change, where, words):
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    block = {k: v for k, v in {**BLOCK, **change}.items()}
    with pytest.raises(ConfigError) as err:
        load_daemon_config(_write(tmp_path, block, flex_state="flex.json"))
    assert where in str(err.value) and words in str(err.value), str(err.value)


def test_an_unset_variable_and_a_missing_state_folder_are_named(tmp_path, monkeypatch):
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)
    with pytest.raises(ConfigError) as err:
        load_daemon_config(_write(tmp_path, BLOCK))
    text = str(err.value)
    assert "dso_openadr3.client_secret_file" in text and "LoadCredential=" in text
    assert "state_dir" in text


def test_the_channel_reads_its_secret_and_keeps_the_capacity_limits(tmp_path, monkeypatch):
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    block = {**BLOCK, "request_payload_types": {"X_FLEX_POWER_TARGET": "POWER"},
             "state_dir": "ven"}
    cfg = load_daemon_config(_write(tmp_path, block))
    with pytest.raises(ConfigError, match="client_secret_file .* cannot read"):
        ven_channel_for(cfg.dso_openadr3, "building-1", start=False)
    (tmp_path / "openadr3-secret").write_text("\n")
    with pytest.raises(ConfigError, match="client_secret_file .* empty"):
        ven_channel_for(cfg.dso_openadr3, "building-1", start=False)
    (tmp_path / "openadr3-secret").write_text("Ven-S3cret-0123456789\n")
    ch = ven_channel_for(cfg.dso_openadr3, "building-1", start=False)
    try:
        assert ch.cfg.client_secret == "Ven-S3cret-0123456789"
        assert "Ven-S3cret" not in repr(ch.cfg)
        assert dict(ch.cfg.request_payload_types) == {
            "IMPORT_CAPACITY_LIMIT": "IMPORT_LIMIT", "EXPORT_CAPACITY_LIMIT": "EXPORT_LIMIT",
            "X_FLEX_POWER_TARGET": "POWER"}
        assert ch.state_dir == tmp_path / "ven"
        assert dso_channels(ch) == [ch]
    finally:
        ch.close(0)


def test_the_shipped_example_config_still_loads():
    root = Path(__file__).resolve().parents[2]
    cfg = load_daemon_config(root / "deploy/daemon.example.yaml")
    assert cfg.dso_openadr3 is None  # commented out as shipped
    text = (root / "deploy/daemon.example.yaml").read_text()
    assert "# dso_openadr3:" in text
    unit = (root / "deploy/prosumer-daemon.service").read_text()
    assert "openadr3-secret:/etc/prosumer-daemon/credentials/" in unit


def test_the_readme_example_loads_as_it_stands_and_with_its_options_uncommented(
        tmp_path, monkeypatch):
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path / "creds"))
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    section = readme.split("### Connecting a DSO over OpenADR 3", 1)[1]
    block = section.split("```yaml\n", 1)[1].split("```", 1)[0]
    as_shipped = yaml.safe_load(block)["dso_openadr3"]
    o = load_daemon_config(_write(tmp_path, as_shipped, flex_state="state/flex.json")
                           ).dso_openadr3
    assert (o.program, o.ven_name, o.poll_s, o.callback) == (
        "flex-zurich-north", "building-1", 60.0, None)
    assert o.client_secret_file == str(tmp_path / "creds" / "openadr3-secret")
    assert o.request_payload_types == {"X_FLEX_POWER_TARGET": "POWER"}  # + the two limits
    every = re.sub(r"^(\s+)# (\w+:)", r"\1\2", block, flags=re.MULTILINE)
    assert every.count("\n") == block.count("\n") and every != block
    o = load_daemon_config(_write(tmp_path, yaml.safe_load(every)["dso_openadr3"])).dso_openadr3
    assert (o.envelope_event, o.state_dir, o.timeout_s, o.retries, o.outbox_max) == (
        "envelope", "/var/lib/prosumer-daemon/openadr3", 5.0, 2, 5000)
    assert (o.callback.listen, o.callback.port) == ("192.168.10.5", 8790)
