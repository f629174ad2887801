"""Site configuration (prosumer_daemon.config) and comfort-band schedules (domain.bands)."""

from __future__ import annotations

import copy
import inspect
from datetime import UTC, datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import pandas as pd
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from prosumer_daemon import config
from prosumer_daemon.config import check_config_main, load_site_config, parse_site_config
from prosumer_daemon.domain.bands import bands_at
from prosumer_daemon.domain.params import BandException, BandRule, BandSchedule
from prosumer_daemon.errors import ConfigError, InputError

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "site.example.yaml"
TZ = "Europe/Zurich"


@pytest.fixture
def example_text() -> str:
    return EXAMPLE.read_text(encoding="utf-8")


@pytest.fixture
def data(example_text) -> dict:
    """The example as a mapping, rooms' comfort schedules unshared (the file uses an anchor)."""
    loaded = yaml.safe_load(example_text)
    return {**loaded, "rooms": [copy.deepcopy(r) for r in loaded["rooms"]]}


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "site.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def line_of(text: str, needle: str) -> int:
    (line,) = [i + 1 for i, row in enumerate(text.splitlines()) if needle in row]
    return line


def problems_of(excinfo) -> dict[str, str]:
    """{path (without the line): message} of a ConfigError."""
    return {where.split(" (line")[0]: message for where, message in excinfo.value.problems}


# ---------------------------------------------------------------------------------------------
# The example file


def test_example_loads_into_site_params():
    site = load_site_config(EXAMPLE)
    assert site.name == "NEST UMAR"
    assert site.timezone == TZ
    assert site.model_dt_min == 15
    assert site.room_names == ("272", "273", "274")
    assert all(0 < r.a <= 1 and r.b_k_per_kw > 0 for r in site.rooms)
    assert site.rooms[1].a < site.rooms[0].a  # the corner room loses more
    assert site.rooms[0].phi_max_kw == 2.0 and site.rooms[2].phi_max_kw is None
    assert site.rooms[2].c_k == 0.0
    room_band = site.rooms[0].band
    assert (room_band.default_lo_c, room_band.default_hi_c) == (22.0, 23.0)
    assert room_band.rules == (BandRule(tuple(range(7)), 8 * 60, 20 * 60, 21.0, 25.0),)
    assert all(r.band == room_band for r in site.rooms)
    assert site.dhw.band.rules == (BandRule((6,), 4 * 60, 6 * 60, 59.0, 60.0),)
    assert site.dhw.e_k_per_l == pytest.approx(-0.1)
    assert (site.battery.capacity_kwh, site.battery.p_ch_max_kw) == (17.5, 5.0)
    assert site.battery.departure_soc_pct is None
    assert (site.ev.capacity_kwh, site.ev.p_ds_max_kw, site.ev.soc_min_pct) == (50.0, 7.0, 20.0)
    assert site.ev.departure_soc_pct == 80.0
    assert site.pv.beta1_kw_per_w_m2 == pytest.approx(-0.0085)
    assert site.horizon.step_minutes == (15,) * 4 + (30,) * 12 + (60,) * 17
    assert sum(site.horizon.step_minutes) == 24 * 60
    assert site.solver.mode == "milp" and site.solver.dhw_binary_steps == 4


def test_every_schema_model_forbids_unknown_keys_and_is_frozen():
    models = [
        obj
        for _, obj in inspect.getmembers(config, inspect.isclass)
        if issubclass(obj, BaseModel) and obj.__module__ == config.__name__
    ]
    assert len(models) > 10
    for model in models:
        assert model.model_config.get("extra") == "forbid", model
        assert model.model_config.get("frozen") is True, model


def test_defaults_for_optional_blocks(data):
    for key in ("solver", "horizon", "model_dt_min"):
        del data[key]
    del data["rooms"][0]["model"]["c_k"]
    del data["dhw"]["model"]["e_amb"]
    site = parse_site_config(data)
    assert site.solver == config.SolverOptions()
    assert site.horizon.step_minutes == (15,) * 4 + (30,) * 12 + (60,) * 17
    assert site.model_dt_min == 15
    assert site.rooms[0].c_k == 0.0 and site.dhw.e_amb == 0.0


def test_uniform_horizon(data):
    data["horizon"] = {"uniform": {"count": 96, "minutes": 15}}
    assert parse_site_config(data).horizon.step_minutes == (15,) * 96


def test_all_binaries_become_none(data):
    data["solver"]["binaries"] = {"dhw": "all", "grid": 0}
    solver = parse_site_config(data).solver
    assert solver.dhw_binary_steps is None
    assert solver.grid_binary_steps == 0
    assert solver.battery_binary_steps == solver.ev_binary_steps == 4


def test_exceptions_and_numeric_room_names_are_converted(data):
    data["rooms"][0]["name"] = 272
    data["rooms"][0]["comfort"]["exceptions"] = [
        {"from": "2021-12-24T00:00", "to": "2021-12-27", "band": [20, 24]}
    ]
    room = parse_site_config(data).rooms[0]
    assert room.name == "272"
    assert room.band.exceptions == (
        BandException("2021-12-24T00:00:00", "2021-12-27T00:00:00", 20.0, 24.0),
    )


def test_unquoted_times_are_read_as_times(tmp_path, example_text):
    # Plain YAML 1.1 reads 20:00 as the base-60 integer 1200 (and 08:00 as text).
    text = example_text.replace('from: "08:00", to: "20:00"', "from: 8:00, to: 20:00")
    text = text.replace('from: "04:00", to: "06:00"', "from: 04:00, to: 06:00")
    site = load_site_config(write(tmp_path, text))
    assert (site.rooms[0].band.rules[0].start_min, site.rooms[0].band.rules[0].end_min) == (
        480,
        1200,
    )
    assert site.dhw.band.rules[0].end_min == 360


# ---------------------------------------------------------------------------------------------
# Errors: path, line, value


def test_error_names_path_line_and_value(tmp_path, example_text):
    text = example_text.replace("a: 0.997 ", "a: 1.5 ")
    line = line_of(text, "a: 1.5 ")
    with pytest.raises(ConfigError) as excinfo:
        load_site_config(write(tmp_path, text))
    message = str(excinfo.value)
    assert f"rooms[1].model.a (line {line}): must be in (0, 1]" in message
    assert "(got 1.5)" in message
    assert "site.yaml" in message
    assert excinfo.value.problems == [
        (f"rooms[1].model.a (line {line})", "must be in (0, 1] (a stable model) (got 1.5)")
    ]


def test_unknown_key_is_rejected_with_its_path(tmp_path, example_text):
    text = example_text.replace("phi_max_kw: 2.0            # optional", "phi_max: 2.0  # optional")
    line = line_of(text, "phi_max: 2.0")
    with pytest.raises(ConfigError) as excinfo:
        load_site_config(write(tmp_path, text))
    (where, message) = excinfo.value.problems[0]
    assert where == f"rooms[0].phi_max (line {line})"
    assert "unknown key" in message and "did you mean phi_max_kw?" in message
    assert "(got 2.0)" in message


def test_unknown_top_level_key(data):
    data["batery"] = {}
    with pytest.raises(ConfigError) as excinfo:
        parse_site_config(data, source="test")
    assert "did you mean battery?" in problems_of(excinfo)["batery"]


def test_all_problems_are_reported_at_once(tmp_path, example_text):
    text = (
        example_text.replace("a: 0.997 ", "a: 0 ")
        .replace("cop: 2.5 ", "cop: -1 ")
        .replace("eta_ds: 0.92", "eta_ds: 1.2")
        .replace("soc_min_pct: 10.0", "soc_min_pct: 110")
        .replace("mode: milp", "mode: lp")
    )
    with pytest.raises(ConfigError) as excinfo:
        load_site_config(write(tmp_path, text))
    found = problems_of(excinfo)
    assert set(found) == {
        "rooms[1].model.a",
        "dhw.cop",
        "ev.eta_ds",
        "battery.soc_min_pct",
        "solver.mode",
    }
    assert "5 problems" in str(excinfo.value)
    for where, message in excinfo.value.problems:
        assert "(line " in where and "(got " in message


def test_missing_key_points_at_its_parent(tmp_path, example_text):
    text = example_text.replace("  capacity_kwh: 17.5\n", "")
    with pytest.raises(ConfigError) as excinfo:
        load_site_config(write(tmp_path, text))
    [(where, message)] = excinfo.value.problems
    assert where == f"battery.capacity_kwh (line {line_of(text, '# stationary Li-ion')})"
    assert message == "required key is missing"


@pytest.mark.parametrize(
    ("mutate", "path", "snippet"),
    [
        (lambda d: d["dhw"]["band"].update(default=[60, 45]), "dhw.band.default", "lo ≤ hi"),
        (lambda d: d["site"].update(timezone="Mars/Olympus"), "site.timezone", "time zone"),
        (lambda d: d["site"].update(timezone="../etc/passwd"), "site.timezone", "time zone"),
        (lambda d: d["site"].update(timezone="Europe"), "site.timezone", "time zone"),
        (lambda d: d["rooms"][2]["model"].update(a=1.0001), "rooms[2].model.a", "(0, 1]"),
        (lambda d: d["dhw"]["model"].update(a=-0.5), "dhw.model.a", "(0, 1]"),
        (lambda d: d["battery"].update(eta_ch=0), "battery.eta_ch", "(0, 1]"),
        (lambda d: d["ev"].update(departure_soc_pct=101), "ev.departure_soc_pct", "[0, 100]"),
        (lambda d: d["ev"].update(soc_min_pct=80), "ev.departure_soc_pct", "soc_min_pct (80)"),
        (lambda d: d["space_heating"].update(cop=0), "space_heating.cop", "> 0"),
        (lambda d: d["space_heating"].update(p_max_kw=0), "space_heating.p_max_kw", "> 0"),
        (lambda d: d["ev"].update(p_ch_max_kw=-7), "ev.p_ch_max_kw", "> 0"),
        (lambda d: d["pv"].update(beta1_kw_per_w_m2=0.0085), "pv.beta1_kw_per_w_m2", "≤ 0"),
        (lambda d: d["weights"].update(w2=float("nan")), "weights.w2", "finite"),
        (lambda d: d["weights"].update(w1="100"), "weights.w1", "valid number"),
        (lambda d: d["solver"].update(mode="lp"), "solver.mode", "milp"),
        (lambda d: d["solver"].update(huber_segments=0), "solver.huber_segments", "≥ 1"),
        (lambda d: d["solver"]["binaries"].update(ev=-1), "solver.binaries.ev", '"all"'),
        (lambda d: d["solver"]["binaries"].update(ev=True), "solver.binaries.ev", '"all"'),
        (lambda d: d["solver"]["binaries"].update(ev="some"), "solver.binaries.ev", '"all"'),
        (lambda d: d.update(model_dt_min=7), "model_dt_min", "divide 60"),
        (lambda d: d.update(rooms=[]), "rooms", "at least 1"),
        (
            lambda d: d["dhw"]["band"]["weekly"][0].update(days=["sun", "sonntag"]),
            "dhw.band.weekly[0].days[1]",
            "weekday",
        ),
        (
            lambda d: d["dhw"]["band"]["weekly"][0].update(to="25:00"),
            "dhw.band.weekly[0].to",
            '"HH:MM"',
        ),
        (
            lambda d: d["dhw"]["band"]["weekly"][0].update({"from": "4h"}),
            "dhw.band.weekly[0].from",
            '"HH:MM"',
        ),
        (
            lambda d: d["dhw"]["band"]["weekly"][0].update({"from": "24:00", "to": "24:00"}),
            "dhw.band.weekly[0].to",
            "later than from (24:00)",
        ),
        (
            lambda d: d["dhw"]["band"]["weekly"][0].update({"from": "22:00", "to": "06:00"}),
            "dhw.band.weekly[0].to",
            "two rules",
        ),
        (
            lambda d: d["dhw"]["band"].update(
                exceptions=[{"from": "2021-12-27T00:00", "to": "2021-12-24T00:00", "band": [1, 2]}]
            ),
            "dhw.band.exceptions[0].to",
            "later than from",
        ),
        (
            lambda d: d["dhw"]["band"].update(
                exceptions=[{"from": "2021-12-24T00:00+01:00", "to": "2021-12-27", "band": [1, 2]}]
            ),
            "dhw.band.exceptions[0].from",
            "without a UTC offset",
        ),
        (
            lambda d: d.update(horizon={"steps": [{"count": 4, "minutes": 10}]}),
            "horizon.steps[0].minutes",
            "multiple of model_dt_min (15 min)",
        ),
        (
            lambda d: d.update(horizon={"uniform": {"count": 96, "minutes": 20}}),
            "horizon.uniform.minutes",
            "multiple of model_dt_min",
        ),
        (
            lambda d: d.update(horizon={"steps": [], "uniform": {"count": 96, "minutes": 15}}),
            "horizon.steps",
            "at least 1",
        ),
        (
            lambda d: d.update(horizon={}),
            "horizon",
            "exactly one",
        ),
        (
            lambda d: d.pop("horizon") and d.update(model_dt_min=20),
            "horizon.steps[0].minutes",
            "default",
        ),
        (lambda d: d["rooms"][2].update(name="272"), "rooms[2].name", "duplicate room name"),
        (lambda d: d["grid"].update(big_m_kw=30), "grid.big_m_kw", "1.5 × the sum"),
    ],
)
def test_invalid_values_are_rejected_with_their_path(data, mutate, path, snippet):
    mutate(data)
    with pytest.raises(ConfigError) as excinfo:
        parse_site_config(data)
    found = problems_of(excinfo)
    assert path in found, excinfo.value
    assert snippet in found[path]


def test_big_m_error_states_the_rule(data):
    data["grid"]["big_m_kw"] = 30
    with pytest.raises(ConfigError) as excinfo:
        parse_site_config(data)
    message = problems_of(excinfo)["grid.big_m_kw"]
    assert "= 34.8 kW" in message  # 1.5 × (1.5 + 1.2 + 5 + 7 + 8.5)
    assert "(got 30)" in message


def test_duplicate_yaml_keys_are_reported(tmp_path, example_text):
    text = example_text.replace("  eta_ch: 0.95 ", "  eta_ch: 0.9\n  eta_ch: 0.95 ")
    with pytest.raises(ConfigError) as excinfo:
        load_site_config(write(tmp_path, text))
    [(where, message)] = excinfo.value.problems
    second = line_of(text, "eta_ch: 0.95 ")
    assert where == f"battery.eta_ch (line {second})"
    assert f"first on line {second - 1}" in message


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="nope.yaml: file not found"):
        load_site_config(path)


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    path = write(tmp_path, "site: {name: x\nrooms: [\n")
    with pytest.raises(ConfigError) as excinfo:
        load_site_config(path)
    assert "site.yaml (line 2, column" in str(excinfo.value)
    assert "YAML syntax error" in str(excinfo.value)


def test_empty_or_non_mapping_file(tmp_path):
    with pytest.raises(ConfigError, match="empty"):
        load_site_config(write(tmp_path, "# nothing\n"))
    with pytest.raises(ConfigError, match=r"\(top level\) \(line 1\): must be a mapping"):
        load_site_config(write(tmp_path, "- a\n- b\n"))


def test_check_config_main_ok(capsys):
    assert check_config_main(EXAMPLE) == 0
    out, err = capsys.readouterr()
    assert out == f"OK: {EXAMPLE} (site NEST UMAR: 3 rooms, horizon 33 steps / 24 h)\n"
    assert err == ""


def test_check_config_main_reports_each_problem(capsys, tmp_path, example_text):
    text = example_text.replace("a: 0.997 ", "a: 1.5 ").replace("cop: 4.0", "cop: 0")
    path = write(tmp_path, text)
    assert check_config_main(path) == 1
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert out == ""
    assert lines[0] == f"{path}: 2 problems"
    assert lines[1].startswith(f"rooms[1].model.a (line {line_of(text, 'a: 1.5 ')}): ")
    assert lines[2].startswith("space_heating.cop (line ") and lines[2].endswith("(got 0)")


def test_check_config_main_missing_file(capsys, tmp_path):
    assert check_config_main(tmp_path / "nope.yaml") == 1
    assert "file not found" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# Comfort bands in local time


@pytest.fixture(scope="module")
def site():
    return load_site_config(EXAMPLE)


def at_local(*args) -> datetime:
    """A local Zurich wall-clock time as a UTC instant (never ambiguous in these tests)."""
    return datetime(*args, tzinfo=ZoneInfo(TZ)).astimezone(UTC)


def utc(*args) -> datetime:
    return datetime(*args, tzinfo=UTC)


def pairs(schedule, times) -> list[tuple[float, float]]:
    lo, hi = bands_at(schedule, times, TZ)
    return list(zip(lo.tolist(), hi.tolist(), strict=True))


@pytest.mark.parametrize("day", [datetime(2021, 11, 1), datetime(2021, 6, 7)])  # Mondays
def test_room_band_on_a_monday(site, day):
    times = [
        at_local(day.year, day.month, day.day, h, m)
        for h, m in [(7, 45), (8, 0), (19, 45), (20, 0)]
    ]
    assert pairs(site.rooms[0].band, times) == [(22, 23), (21, 25), (21, 25), (22, 23)]


def test_tank_legionella_band_on_sunday_morning(site):
    times = [at_local(2021, 11, 7, h, m) for h, m in [(3, 45), (4, 0), (5, 45), (6, 0)]]
    times.append(at_local(2021, 11, 8, 4, 30))  # Monday
    assert pairs(site.dhw.band, times) == [(45, 60), (59, 60), (59, 60), (45, 60), (45, 60)]


def test_dst_end_2021_10_31(site):
    # 01:00 UTC: 03:00 CEST becomes 02:00 CET; local 04:00–06:00 is 03:00–05:00 UTC that day.
    times = [utc(2021, 10, 31, 2, 45), utc(2021, 10, 31, 3, 0), utc(2021, 10, 31, 4, 45)]
    times.append(utc(2021, 10, 31, 5, 0))
    assert pairs(site.dhw.band, times) == [(45, 60), (59, 60), (59, 60), (45, 60)]
    # Around the switch itself: a rule on the repeated local hour 02:00–03:00 holds twice.
    night = BandSchedule(0.0, 1.0, (BandRule((6,), 120, 180, 10.0, 11.0),))
    times = [utc(2021, 10, 30, 23, 45), utc(2021, 10, 31, 0, 0), utc(2021, 10, 31, 0, 45)]
    times += [utc(2021, 10, 31, 1, 0), utc(2021, 10, 31, 1, 45), utc(2021, 10, 31, 2, 0)]
    assert pairs(night, times) == [(0, 1), (10, 11), (10, 11), (10, 11), (10, 11), (0, 1)]
    # The 25-hour local day has 100 quarter-hours, 48 of them in 08:00–20:00.
    day = pd.date_range(
        utc(2021, 10, 30, 22), utc(2021, 10, 31, 23), freq="15min", inclusive="left"
    )
    lo, _ = bands_at(site.rooms[0].band, day, TZ)
    assert len(day) == 100 and int((lo == 21).sum()) == 48
    assert lo[day.get_loc(utc(2021, 10, 31, 7, 0))] == 21  # 08:00 CET
    assert lo[day.get_loc(utc(2021, 10, 31, 6, 45))] == 22


def test_dst_start_2022_03_27(site):
    # 01:00 UTC: 02:00 CET becomes 03:00 CEST; local 04:00 is 02:00 UTC, 08:00 is 06:00 UTC.
    times = [utc(2022, 3, 27, 1, 45), utc(2022, 3, 27, 2, 0), utc(2022, 3, 27, 3, 45)]
    times.append(utc(2022, 3, 27, 4, 0))
    assert pairs(site.dhw.band, times) == [(45, 60), (59, 60), (59, 60), (45, 60)]
    times = [utc(2022, 3, 27, 5, 45), utc(2022, 3, 27, 6, 0), utc(2022, 3, 27, 18, 0)]
    assert pairs(site.rooms[0].band, times) == [(22, 23), (21, 25), (22, 23)]
    night = BandSchedule(0.0, 1.0, (BandRule((6,), 120, 180, 10.0, 11.0),))  # does not exist
    assert pairs(night, [utc(2022, 3, 27, 0, 59), utc(2022, 3, 27, 1, 0)]) == [(0, 1), (0, 1)]
    day = pd.date_range(utc(2022, 3, 26, 23), utc(2022, 3, 27, 22), freq="15min", inclusive="left")
    assert len(day) == 92 and int((bands_at(site.rooms[0].band, day, TZ)[0] == 21).sum()) == 48


def test_exceptions_win_over_rules_and_later_rules_win(site):
    rules = site.rooms[0].band.rules + (BandRule((4,), 600, 660, 23.0, 24.0),)  # Fri 10–11
    schedule = BandSchedule(
        22.0,
        23.0,
        rules,
        (BandException("2021-12-24T00:00:00", "2021-12-27T00:00:00", 20.0, 24.0),),
    )
    times = [
        at_local(2021, 12, 17, 10, 30),  # Friday: the later rule wins
        at_local(2021, 12, 24, 10, 30),  # Friday in the exception
        at_local(2021, 12, 26, 23, 45),
        at_local(2021, 12, 27, 0, 0),  # exception over (end exclusive), night band
        at_local(2021, 12, 27, 9, 0),
    ]
    assert pairs(schedule, times) == [(23, 24), (20, 24), (20, 24), (22, 23), (21, 25)]


def test_inputs_index_list_and_empty(site):
    times = pd.date_range(utc(2021, 11, 1, 6), periods=8, freq="15min")
    lo_a, hi_a = bands_at(site.rooms[0].band, times, TZ)
    lo_b, hi_b = bands_at(site.rooms[0].band, list(times.to_pydatetime()), TZ)
    assert lo_a.tolist() == lo_b.tolist() and hi_a.tolist() == hi_b.tolist()
    other_zone = [t.astimezone(ZoneInfo("America/New_York")) for t in times.to_pydatetime()]
    assert bands_at(site.rooms[0].band, other_zone, TZ)[0].tolist() == lo_a.tolist()
    lo, hi = bands_at(site.rooms[0].band, [], TZ)
    assert lo.shape == hi.shape == (0,)


def test_naive_instants_are_rejected(site):
    with pytest.raises(InputError):
        bands_at(site.rooms[0].band, [datetime(2021, 11, 1, 8)], TZ)
    with pytest.raises(InputError):
        bands_at(site.rooms[0].band, pd.date_range("2021-11-01", periods=3, freq="h"), TZ)


def test_bands_at_many_rules_and_an_exception(site):
    """(Its speed is measured by ``benchmarks/bench_comfort_bands.py``.)"""
    schedule = BandSchedule(
        22.0,
        23.0,
        site.rooms[0].band.rules * 3,
        (BandException("2021-12-24T00:00:00", "2021-12-27T00:00:00", 20.0, 24.0),),
    )
    times = list(pd.date_range(utc(2021, 10, 30, 22), periods=100, freq="15min").to_pydatetime())
    lo, hi = bands_at(schedule, times, TZ)
    assert len(lo) == len(hi) == 100 and all(a <= b for a, b in zip(lo, hi, strict=True))


def reference_band(schedule: BandSchedule, t: datetime, tz: str) -> tuple[float, float]:
    """Naive per-instant implementation of the schedule's rules."""
    local = t.astimezone(ZoneInfo(tz))
    band = (schedule.default_lo_c, schedule.default_hi_c)
    minute = local.hour * 60 + local.minute + (local.second + local.microsecond / 1e6) / 60
    for rule in schedule.rules:
        if local.weekday() in rule.weekdays and rule.start_min <= minute < rule.end_min:
            band = (rule.lo_c, rule.hi_c)
    wall = local.replace(tzinfo=None)
    for exc in schedule.exceptions:
        start, end = datetime.fromisoformat(exc.start_local), datetime.fromisoformat(exc.end_local)
        if start <= wall < end:
            band = (exc.lo_c, exc.hi_c)
    return band


temperatures = st.integers(0, 80).map(float)
bands = st.tuples(temperatures, temperatures).map(sorted)


@st.composite
def rules(draw) -> BandRule:
    start = draw(st.integers(0, 24 * 60 - 1))
    end = draw(st.integers(start + 1, 24 * 60))
    days = draw(st.sets(st.integers(0, 6), min_size=1))
    lo, hi = draw(bands)
    return BandRule(tuple(sorted(days)), start, end, lo, hi)


@st.composite
def exceptions(draw) -> BandException:
    start = datetime(2021, 10, 24) + timedelta(minutes=draw(st.integers(0, 170 * 24 * 60)))
    end = start + timedelta(minutes=draw(st.integers(1, 3 * 24 * 60)))
    lo, hi = draw(bands)
    return BandException(start.isoformat(), end.isoformat(), lo, hi)


@st.composite
def schedules(draw) -> BandSchedule:
    lo, hi = draw(bands)
    return BandSchedule(
        lo,
        hi,
        tuple(draw(st.lists(rules(), max_size=5))),
        tuple(draw(st.lists(exceptions(), max_size=3))),
    )


dst_switches = st.sampled_from([utc(2021, 10, 31, 1), utc(2022, 3, 27, 1)])
instants = st.one_of(
    st.builds(
        lambda switch, seconds: switch + timedelta(seconds=seconds),
        dst_switches,
        st.integers(-3 * 86400, 3 * 86400),
    ),
    st.datetimes(datetime(2021, 10, 20), datetime(2022, 4, 10), timezones=st.just(UTC)),
)


@settings(max_examples=200, deadline=None)
@given(schedule=schedules(), times=st.lists(instants, min_size=1, max_size=40))
def test_bands_match_a_naive_reference(schedule, times):
    lo, hi = bands_at(schedule, times, TZ)
    assert (lo <= hi).all()
    expected = [reference_band(schedule, t, TZ) for t in times]
    assert list(zip(lo.tolist(), hi.tolist(), strict=True)) == expected
