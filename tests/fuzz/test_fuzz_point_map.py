"""Fuzzing the point maps (issue 6, bad input): every mutation of ``config/points/*.example.yaml``
either validates or raises ``ConfigError`` with its problems — never any other exception — and an
accepted map only holds finite scales/offsets and consistent limits.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adapters.points import from_raw, load_point_map, parse_point_map, to_raw
from prosumer_daemon.errors import ConfigError
from tests.support.mutations import broken_text, mutated

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted((ROOT / "config/points").glob("*.example.yaml"))
TEXTS = {p.name: p.read_text(encoding="utf-8") for p in FILES}
DOCS = {name: yaml.safe_load(text) for name, text in TEXTS.items()}
FUZZ = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
_DIR = Path(tempfile.mkdtemp(prefix="fuzz-points-"))


def _usable(pmap) -> None:
    for name, p in pmap.points.items():
        assert math.isfinite(p.scale) and p.scale != 0 and math.isfinite(p.offset), name
        if p.min is not None and p.max is not None:
            assert p.min <= p.max, name
        if p.writable and p.min is not None and p.type != "BOOL":
            to_raw(p, p.min)  # the limits themselves can be converted
            from_raw(p, to_raw(p, p.min))


def _check_error(err: ConfigError) -> None:
    assert str(err).strip() and err.problems


def test_examples_are_valid():
    assert len(FILES) == 4  # secure, lab, TwinCAT LREAL, Modbus
    for name, doc in DOCS.items():
        _usable(parse_point_map(doc, name))


@FUZZ
@given(st.sampled_from(sorted(DOCS)).flatmap(lambda n: mutated(DOCS[n])))
def test_mutated_point_maps_validate_or_raise_config_error(doc):
    try:
        pmap = parse_point_map(doc, "fuzz")
    except ConfigError as err:
        _check_error(err)
    else:
        _usable(pmap)


@FUZZ
@given(st.sampled_from(sorted(TEXTS)).flatmap(lambda n: broken_text(TEXTS[n])))
def test_broken_point_map_text_loads_or_raises_config_error(text):
    path = _DIR / "points.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        pmap = load_point_map(path)
    except ConfigError as err:
        _check_error(err)
    else:
        _usable(pmap)


def test_binary_and_missing_point_maps_raise_config_error():
    path = _DIR / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00device: {name: \x80}")
    for p in (path, _DIR / "missing.yaml"):
        try:
            load_point_map(p)
        except ConfigError as err:
            _check_error(err)
        else:  # pragma: no cover
            raise AssertionError(f"{p} loaded")
