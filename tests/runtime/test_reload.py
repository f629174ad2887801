"""Config hot reload: a valid edit replaces the config and names the sections; a bad edit keeps
the previous config and is logged once."""

import shutil
from pathlib import Path

import pytest
from structlog.testing import capture_logs

from prosumer_daemon.errors import ConfigError
from prosumer_daemon.runtime.reload import ConfigReloader

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "site.example.yaml"


@pytest.fixture
def cfg(tmp_path):
    p = tmp_path / "site.yaml"
    shutil.copy(EXAMPLE, p)
    return p


def edit(p: Path, old: str, new: str) -> None:
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))


def test_unchanged_and_touch(cfg):
    r = ConfigReloader(cfg)
    assert r.current().name == "NEST UMAR"
    assert r.poll().status == "unchanged"
    cfg.touch()
    assert r.poll().status == "unchanged"  # same content


def test_band_and_weight_edit_is_not_structural(cfg):
    r = ConfigReloader(cfg)
    before = r.current()
    edit(cfg, "default: [22.0, 23.0]", "default: [21.5, 23.0]")
    edit(cfg, "w2: 1000 ", "w2: 1200 ")
    res = r.poll()
    assert res.reloaded and set(res.changed) == {"bands", "weights"} and not res.structural
    assert r.current() is not before and r.current().weights.w2 == 1200
    assert r.current().rooms[0].band.default_lo_c == 21.5
    assert r.poll().status == "unchanged"


def test_structural_edit(cfg):
    r = ConfigReloader(cfg)
    edit(cfg, "big_m_kw: 50.0", "big_m_kw: 60.0")
    edit(cfg, "phi_max_kw: 2.0 ", "phi_max_kw: 2.5 ")
    res = r.poll()
    assert res.reloaded and set(res.changed) == {"grid", "rooms"} and res.structural


def test_bad_yaml_keeps_previous_config_and_logs_once(cfg):
    r = ConfigReloader(cfg)
    good = r.current()
    text = cfg.read_text()
    with capture_logs() as logs:
        cfg.write_text(text.replace("w2: 1000 ", "w2: [1000 "))  # YAML syntax error
        res = r.poll()
        assert res.status == "rejected" and "YAML syntax error" in res.message
        assert r.current() is good
        cfg.write_text(cfg.read_text() + "\n")  # another bad version: logged again
        assert r.poll().status == "rejected"
        assert r.poll().message  # the file is unchanged: no new log, still reported
    assert [e["event"] for e in logs] == ["config_rejected", "config_rejected"]
    assert r.current() is good
    cfg.write_text(text.replace("w1: 100 ", "w1: 150 "))
    res = r.poll()
    assert res.reloaded and res.changed == ("weights",) and r.last_error is None


def test_invalid_value_rejected_with_path(cfg):
    r = ConfigReloader(cfg)
    edit(cfg, "a: 0.9975", "a: 1.5")
    with capture_logs() as logs:
        res = r.poll()
        res2 = r.poll()
    assert res.status == "rejected" and "rooms[0].model.a" in res.message
    assert res2.status == "unchanged" and "rooms[0].model.a" in res2.message
    assert len(logs) == 1
    assert r.current().rooms[0].a == 0.9975


def test_deleted_file_keeps_config(cfg):
    r = ConfigReloader(cfg)
    cfg.unlink()
    res = r.poll()
    assert res.status == "rejected" and "file not found" in res.message
    assert r.current().name == "NEST UMAR"


def test_first_load_must_succeed(tmp_path):
    bad = tmp_path / "site.yaml"
    bad.write_text("rooms: [")
    with pytest.raises(ConfigError):
        ConfigReloader(bad)


def test_custom_loader(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("a")
    calls = []
    r = ConfigReloader(p, loader=lambda path: calls.append(path) or "site")
    assert r.current() == "site" and calls == [p]
