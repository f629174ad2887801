"""Plausibility of the site file (issue 15 item 3): comfort bands of rooms and tank within limits,
the tank's weekly Legionella rule required unless switched off with a reason, warnings for unusual
but legal values — every message naming the YAML path, its line and the limit; the same checks
on hot reload, where a bad edit keeps the last good configuration."""

from __future__ import annotations

from pathlib import Path

import pytest

from prosumer_daemon.config import (
    check_config_main,
    check_site_config,
    load_site_config,
)
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.runtime.reload import ConfigReloader

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "site.example.yaml"
TEXT = EXAMPLE.read_text(encoding="utf-8")
LEGIONELLA_LINE = '      - {days: [sun], from: "04:00", to: "06:00", band: [59.0, 60.0]}\n'
TANK_WEEKLY = ("    weekly:                    # Legionella: 59–60 °C on Sunday morning 4–6 am "
               "(paper)\n")


def edited(old: str, new: str, text: str = TEXT) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def line_of(text: str, needle: str) -> int:
    (line,) = [i + 1 for i, row in enumerate(text.splitlines())
               if needle in row and not row.lstrip().startswith("#")]
    return line


def problems(tmp_path: Path, text: str) -> list[tuple[str, str]]:
    path = tmp_path / "site.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as excinfo:
        load_site_config(path)
    return excinfo.value.problems


# Each bad edit of the issue: (edit, the line it is on, path, the words naming the limit)
BAD_EDITS = {
    "room band 72-74 °C (°F)": (
        ("default: [22.0, 23.0]", "default: [72.0, 74.0]"), "default: [72.0, 74.0]",
        "rooms[0].comfort.default",
        "upper bound 74 °C is above the limit for a room, 30 °C (room comfort bands: 10–30 °C, "
        "≥ 0.5 K wide; °F? temperatures are in °C) (got [72.0, 74.0])"),
    "room band 5-6 °C": (
        ("default: [22.0, 23.0]", "default: [5.0, 6.0]"), "default: [5.0, 6.0]",
        "rooms[0].comfort.default",
        "lower bound 5 °C is below the limit for a room, 10 °C (room comfort bands: 10–30 °C, "
        "≥ 0.5 K wide) (got [5.0, 6.0])"),
    "room band 0.2 K wide": (
        ("band: [21.0, 25.0]", "band: [21.0, 21.2]"), "band: [21.0, 21.2]",
        "rooms[0].comfort.weekly[0].band",
        "0.2 K wide, narrower than the minimum for a room, 0.5 K"),
    "tank 45-95 °C": (
        ("default: [45.0, 60.0]", "default: [45.0, 95.0]"), "default: [45.0, 95.0]",
        "dhw.band.default",
        "upper bound 95 °C is above the limit for the tank, 75 °C (tank bands: 20–75 °C, "
        "≥ 1 K wide) (got [45.0, 95.0])"),
    "weekly: [] on the tank": (
        (TANK_WEEKLY + LEGIONELLA_LINE, "    weekly: []\n"), "weekly: []", "dhw.band.weekly",
        "no Legionella rule: the tank needs a weekly rule holding ≥ 55 °C for ≥ 60 min"),
    "the Legionella rule deleted": (
        (LEGIONELLA_LINE, ""), "# Legionella: 59–60", "dhw.band.weekly",
        "no Legionella rule: the tank needs a weekly rule holding ≥ 55 °C for ≥ 60 min"),
    "a 45-60 °C Legionella band": (
        ("band: [59.0, 60.0]", "band: [45.0, 60.0]"), "band: [45.0, 60.0]",
        "dhw.band.weekly[0].band",
        "not a Legionella rule: lower bound 45 °C is below 55 °C"),
    "a 30-min Legionella rule": (
        ('to: "06:00", band: [59.0', 'to: "04:30", band: [59.0'), 'to: "04:30"',
        "dhw.band.weekly[0].to", "the Legionella rule lasts 30 min, less than 60 min"),
}


@pytest.mark.parametrize("name", BAD_EDITS)
def test_each_bad_edit_is_rejected_naming_path_line_and_limit(tmp_path, name):
    (old, new), needle, path, words = BAD_EDITS[name]
    text = edited(old, new)
    found = problems(tmp_path, text)
    where = f"{path} (line {line_of(text, needle)})"
    assert where in dict(found), found
    assert words in dict(found)[where], found


def test_the_legionella_message_says_how_to_fix_it(tmp_path):
    found = dict(problems(tmp_path, edited(LEGIONELLA_LINE, "")))
    (message,) = found.values()
    assert "Input should be a valid list" not in message
    assert '- {days: [sun], from: "04:00", to: "06:00", band: [59.0, 60.0]}' in message
    assert 'dhw.legionella: {disabled: true, reason: "…"}' in message


def test_bands_of_exceptions_and_every_room_are_checked(tmp_path):
    text = edited("exceptions: []           # e.g.",
                  'exceptions: [{from: "2021-12-24T00:00", to: "2021-12-27T00:00", '
                  'band: [8.0, 12.0]}]  # e.g.')
    found = dict(problems(tmp_path, text))
    line = line_of(text, "band: [8.0, 12.0]")
    # the three rooms share the schedule through a YAML anchor: each is named, on its line
    assert [w for w in found] == [f"rooms[{i}].comfort.exceptions[0].band (line {line})"
                                  for i in range(3)]
    assert all("lower bound 8 °C is below the limit for a room, 10 °C" in m
               for m in found.values())


def test_legionella_rule_may_be_switched_off_with_a_reason_and_is_then_a_warning(tmp_path):
    text = edited(LEGIONELLA_LINE, "").replace(
        "  band:                        # average tank temperature",
        "  legionella: {disabled: true, reason: \"the electric heater disinfects at 65 °C "
        "every Monday\"}\n  band:                        # average tank temperature")
    path = tmp_path / "site.yaml"
    path.write_text(text, encoding="utf-8")
    checked = check_site_config(path)
    assert checked.site.dhw.band.rules == ()
    line = line_of(text, "legionella: {disabled")
    assert checked.warnings == (
        f"dhw.legionella (line {line}): the weekly Legionella rule is switched off: the "
        "electric heater disinfects at 65 °C every Monday",)


@pytest.mark.parametrize("legionella", ["{disabled: true}", '{disabled: true, reason: "no"}'])
def test_switching_the_legionella_rule_off_needs_a_reason(tmp_path, legionella):
    text = TEXT.replace("  band:                        # average tank temperature",
                        f"  legionella: {legionella}\n  band:                        #")
    found = dict(problems(tmp_path, text))
    where = f"dhw.legionella (line {line_of(text, 'legionella: {disabled')})"
    assert "disabled: true needs a reason" in found[where], found


def test_unusual_but_legal_values_are_warnings_printed_by_check_config(tmp_path, capsys):
    text = edited("default: [22.0, 23.0]", "default: [17.0, 23.0]")
    text = edited("default: [45.0, 60.0]", "default: [45.0, 70.0]", text)
    summer = ('    exceptions: [{from: "2021-07-01T00:00", to: "2021-07-22T00:00", '
              'band: [30.0, 60.0]}]\n')
    text = text.replace("    plan_margin_hi_k: 1.5 ", summer + "    plan_margin_hi_k: 1.5 ")
    path = tmp_path / "site.yaml"
    path.write_text(text, encoding="utf-8")
    assert check_config_main(path) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"OK: {path} (") and out.rstrip().endswith(", 6 warnings")
    warnings = err.splitlines()
    room = line_of(text, "default: [17.0, 23.0]")
    assert warnings[0] == (
        f"warning: rooms[0].comfort.default (line {room}): lower bound 17 °C is unusually low "
        "for an occupied room (WHO: ≥ 18 °C in the cold season; the limit is 10 °C) "
        "(got [17.0, 23.0])")
    assert sum("upper bound 70 °C is above 65 °C: scalding" in w for w in warnings) == 1
    assert sum("lower bound 30 °C: a tank below 40 °C" in w for w in warnings) == 1
    assert any(w.startswith("warning: dhw.band.exceptions[0] (line ") and
               "lasts 21 days below 55 °C" in w for w in warnings), warnings
    assert len(warnings) == 6  # three rooms share the band; tank default; exception ×2


def test_the_example_has_no_warnings():
    assert check_site_config(EXAMPLE).warnings == ()


def test_hot_reload_rejects_each_bad_edit_and_keeps_the_last_good_config(tmp_path):
    path = tmp_path / "site.yaml"
    path.write_text(TEXT, encoding="utf-8")
    reloader = ConfigReloader(path)
    good = reloader.current()
    for name, ((old, new), _, where, words) in BAD_EDITS.items():
        path.write_text(edited(old, new), encoding="utf-8")
        res = reloader.poll()
        assert res.status == "rejected", name
        assert where in res.message and words in res.message, (name, res.message)
        assert reloader.current() is good
    path.write_text(edited("default: [22.0, 23.0]", "default: [17.0, 23.0]"), encoding="utf-8")
    res = reloader.poll()
    assert res.reloaded and reloader.current().rooms[0].band.default_lo_c == 17.0
    assert len(reloader.warnings) == 3 and "unusually low" in reloader.warnings[0]


def test_a_rejection_is_summarised_until_a_good_version_is_in_force(tmp_path):
    path = tmp_path / "site.yaml"
    path.write_text(TEXT, encoding="utf-8")
    reloader = ConfigReloader(path)
    version = reloader.version
    assert reloader.summary() == "" and reloader.rejected is None and len(version) == 12
    path.write_text(edited("default: [45.0, 60.0]", "default: [45.0, 95.0]"), encoding="utf-8")
    reloader.poll()
    line = line_of(path.read_text(), "[45.0, 95.0]")
    assert reloader.summary() == (
        f"site config edit REJECTED, running the last good version {version}: "
        f"dhw.band.default (line {line}): upper bound 95 °C is above the limit for the tank, "
        "75 °C (tank bands: 20–75 °C, ≥ 1 K wide) (got [45.0, 95.0])")
    assert reloader.rejected.to_json()["problems"] == [reloader.summary().split(": ", 1)[1]]
    assert reloader.poll().status == "unchanged" and reloader.summary()  # still shown
    path.write_text(TEXT, encoding="utf-8")  # reverted: the good version again
    reloader.poll()
    assert reloader.summary() == "" and reloader.rejected is None and reloader.version == version


def test_a_legionella_rule_split_at_midnight_counts_as_one(tmp_path):
    """The schedule format asks a rule across midnight to be split; the two halves together
    hold the tank hot long enough (30 + 30 min), each alone would not."""
    from prosumer_daemon.config import load_site_config

    text = Path("config/site.example.yaml").read_text().replace(
        '      - {days: [sun], from: "04:00", to: "06:00", band: [59.0, 60.0]}',
        '      - {days: [sat], from: "23:30", to: "24:00", band: [59.0, 60.0]}\n'
        '      - {days: [sun], from: "00:00", to: "00:30", band: [59.0, 60.0]}')
    path = tmp_path / "site.yaml"
    path.write_text(text)
    assert load_site_config(path).dhw.band.rules[0].lo_c == 59.0
    short = text.replace('from: "00:00", to: "00:30"', 'from: "00:10", to: "00:30"')
    path.write_text(short)
    with pytest.raises(ConfigError, match="less than 60 min"):
        load_site_config(path)
