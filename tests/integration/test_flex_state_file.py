"""The envelope stage's state file: an unreadable one is set aside with a logged error (the
daemon starts with no commitments instead of crashing), a missing one is a fresh start."""

from __future__ import annotations

from pathlib import Path

from structlog.testing import capture_logs

from prosumer_daemon import app as root
from prosumer_daemon.config import load_site_config
from prosumer_daemon.optimization.mpc import MpcController

ROOT = Path(__file__).resolve().parents[2]


def _stage(path):
    site = load_site_config(ROOT / "config/site.example.yaml")
    return root.flex_stage(site, MpcController(site), site_id="t", state_path=path)


def test_missing_state_file_is_a_fresh_start(tmp_path):
    with capture_logs() as logs:
        stage = _stage(tmp_path / "flex-state.json")
    assert stage.agent.service.commitments == {} and logs == []


def test_unreadable_state_file_is_set_aside_and_logged(tmp_path):
    path = tmp_path / "flex-state.json"
    for text in ('{"version": 1, "site_id": "t"', '{"version": 2, "site_id": "t"}'):
        path.write_text(text)
        with capture_logs() as logs:
            stage = _stage(path)
        assert stage.agent.service.commitments == {}
        (err,) = [e for e in logs if e["event"] == "flex_state_unreadable"]
        assert not path.exists() and Path(err["set_aside"]).read_text() == text
        Path(err["set_aside"]).unlink()
