"""Small fleet files for the fleet tests: tiny buildings (one room, one day, one day of history,
no identification) on the shipped base site and twin."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SITE = ROOT / "config" / "site.example.yaml"
TWIN = ROOT / "config" / "twin.example.yaml"


def tiny_spec(path: Path, body: str, *, controllers="[baseline]", envelope_at="[]") -> Path:
    """A fleet file at ``path``: the tiny period and base, then ``body`` (buildings/generator)."""
    path.write_text(
        "name: tiny\nseed: 3\n"
        "period: {start: 2021-11-17, days: 1, history_days: 1}\n"
        f"controllers: {controllers}\nenvelope_at: {envelope_at}\nidentify: false\n"
        f"base: {{site: {SITE}, twin: {TWIN}}}\n" + body, encoding="utf-8")
    return path


@pytest.fixture
def make_spec(tmp_path):
    def make(body: str, name: str = "fleet.yaml", **kw) -> Path:
        return tiny_spec(tmp_path / name, body, **kw)
    return make
