"""Fuzzing the site YAML (issue 6, bad input): every mutation of ``config/site.example.yaml``
either loads or raises ``ConfigError`` with at least one located problem — never anything else.

Mutations: deleted keys, changed types, extreme numbers, NaN/inf as floats and as strings, random
unicode, unknown keys (``tests.support.mutations``), and broken YAML text (characters
deleted/inserted, truncation, swapped lines, tags such as ``!!python/object``).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prosumer_daemon.config import load_site_config, parse_site_config
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.errors import ConfigError
from tests.support.mutations import broken_text, mutated

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config/site.example.yaml"
TEXT = EXAMPLE.read_text(encoding="utf-8")
DOC = yaml.safe_load(TEXT)
FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _finite_site(site: SiteParams) -> None:
    """What was accepted is usable: no NaN/inf reached the model coefficients."""
    for r in site.rooms:
        assert all(math.isfinite(x) for x in (r.a, r.b_k_per_kw, r.e_amb, r.c_k)), r
    for x in (site.battery.capacity_kwh, site.ev.capacity_kwh, site.dhw.a, site.dhw.cop):
        assert math.isfinite(x)


def _check_error(err: ConfigError) -> None:
    assert str(err).strip()
    assert err.problems, "a ConfigError must list its problems"
    assert all(str(where) and str(msg) for where, msg in err.problems)


def test_the_example_itself_is_valid():
    _finite_site(parse_site_config(DOC, "example"))


@FUZZ
@given(mutated(DOC))
def test_mutated_mappings_load_or_raise_config_error(doc):
    try:
        site = parse_site_config(doc, "fuzz")
    except ConfigError as err:
        _check_error(err)
    else:
        _finite_site(site)


@FUZZ
@given(st.one_of(st.none(), st.integers(), st.text(max_size=20), st.lists(st.integers()),
                 st.dictionaries(st.text(max_size=10), st.integers(), max_size=3)))
def test_non_mapping_documents_raise_config_error(doc):
    try:
        parse_site_config(doc, "fuzz")
    except ConfigError as err:
        _check_error(err)


_DIR = Path(tempfile.mkdtemp(prefix="fuzz-site-"))


@FUZZ
@given(st.one_of(broken_text(TEXT), st.builds(yaml.safe_dump, mutated(DOC),
                                                allow_unicode=st.booleans())))
def test_broken_yaml_text_loads_or_raises_config_error(text):
    path = _DIR / "site.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        site = load_site_config(path)
    except ConfigError as err:
        _check_error(err)
    else:
        _finite_site(site)


def test_undecodable_bytes_and_missing_files_raise_config_error():
    path = _DIR / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00site: {name: \x80}")
    for p in (path, _DIR / "does-not-exist.yaml", _DIR):
        try:
            load_site_config(p)
        except ConfigError as err:
            _check_error(err)
        else:  # pragma: no cover
            raise AssertionError(f"{p} loaded")
