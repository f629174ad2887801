"""The fleet specification: the shipped example, the seeded generator and every problem reported
with its YAML path and line."""

import pytest

from prosumer_daemon.errors import ConfigError
from prosumer_daemon.fleet.spec import load_fleet
from tests.fleet.conftest import ROOT


def test_shipped_example_has_four_different_buildings():
    plan = load_fleet(ROOT / "config" / "fleet.example.yaml")
    assert [b.id for b in plan.buildings] == ["umar", "flat-small", "house-family",
                                              "house-efficient"]
    params = [b.model_dump(exclude={"id", "seed"}) for b in plan.buildings]
    assert len({repr(sorted(p.items())) for p in params}) == 4
    assert plan.controllers == ("mpc", "baseline", "selfconsumption", "perfect")
    assert [t.isoformat() for t in plan.instants_utc] == ["2021-11-17T17:00:00+00:00"]
    assert len({b.seed for b in plan.buildings}) == 4
    assert load_fleet(ROOT / "config" / "fleet.example.yaml", days=2).days == 2


def test_generator_is_seeded_and_each_building_depends_only_on_its_index(make_spec):
    gen = ("generator:\n  count: {n}\n  rooms: {{integers: [1, 30]}}\n"
           "  tank_l: {{choice: [200, 300, 500], weights: [1, 2, 1]}}\n"
           "  insulation_scale: {{normal: [1.0, 0.3], clip: [0.5, 1.8]}}\n"
           "  ev: {{bernoulli: 0.5}}\n  battery_kwh: {{uniform: [0, 20], round_to: 0.5}}\n")
    three = load_fleet(make_spec(gen.format(n=3), "a.yaml")).buildings
    five = load_fleet(make_spec(gen.format(n=5), "b.yaml")).buildings
    again = load_fleet(make_spec(gen.format(n=5), "c.yaml")).buildings
    assert [b.id for b in five] == ["b-0001", "b-0002", "b-0003", "b-0004", "b-0005"]
    assert five == again
    assert five[:3] == three
    for b in five:
        assert 1 <= b.rooms <= 30 and b.tank_l in (200, 300, 500)
        assert 0.5 <= b.insulation_scale <= 1.8 and b.battery_kwh * 2 == int(b.battery_kwh * 2)
    assert len({(b.rooms, b.tank_l, b.insulation_scale) for b in five}) > 1


def _problems(path):
    with pytest.raises(ConfigError) as err:
        load_fleet(path)
    return dict(err.value.problems), str(err.value)


def test_unknown_keys_and_ranges_are_named_with_path_and_line(make_spec):
    path = make_spec("buildings:\n"
                     "  - id: a\n"
                     "    romos: 2\n"
                     "  - id: b\n"
                     "    rooms: 40\n"
                     "    tank_l: -5\n")
    problems, text = _problems(path)
    assert "fleet specification" in text
    assert problems["buildings[0].romos (line 10)"].startswith("unknown key (did you mean rooms?)")
    assert "less than or equal to 30" in problems["buildings[1].rooms (line 12)"]
    assert "(got 40)" in problems["buildings[1].rooms (line 12)"]
    assert "buildings[1].tank_l (line 13)" in problems


def test_cross_checks(make_spec):
    problems, _ = _problems(make_spec("generator:\n  count: 2\n  pv_kwp: {normal: [5, 1]}\n"
                                      "  rooms: {uniform: [1, 2], integers: [1, 3]}\n"))
    assert problems["generator.pv_kwp (line 10)"].startswith("a normal draw needs clip")
    assert "exactly one of" in problems["generator.rooms (line 11)"]
    path = make_spec("generator:\n  count: 2\n  tank_l: {uniform: [10, 300]}\n"
                     "  ev: {uniform: [0, 1]}\n",
                     envelope_at='["18:07", "2021-11-19T12:00", "noon"]')
    problems, _ = _problems(path)
    where = {k.split(" (")[0]: v for k, v in problems.items()}
    assert "greater than or equal to 50" in where["generator.tank_l"]
    assert "the draws reach 10.0" in where["generator.tank_l"]
    assert "needs true/false" in where["generator.ev"]
    assert where["envelope_at[0]"].startswith("must be on a quarter hour")
    assert where["envelope_at[1]"].startswith("must lie in the test period")
    assert where["envelope_at[2]"].startswith('must be a local "HH:MM"')


def test_duplicate_ids_period_and_base_files(make_spec, tmp_path):
    problems, _ = _problems(make_spec("buildings:\n  - {id: a}\n  - {id: a}\n"))
    assert any(k.startswith("buildings[1].id (line 10)") and "duplicate building id 'a'" in v
               for k, v in problems.items())
    path = tmp_path / "p.yaml"
    path.write_text("name: x\nperiod: {start: 2021-12-28, days: 3}\nbase: {site: nope.yaml}\n"
                    "buildings: [{id: a}]\n")
    problems, _ = _problems(path)
    assert any(k.startswith("period (line 2)") and "2021-11-02" in v for k, v in problems.items())
    assert any(k.startswith("base.site (line 3)") and "file not found" in v
               for k, v in problems.items())
    path.write_text("name: x\nperiod: {start: 2021-11-20}\n")
    problems, _ = _problems(path)
    assert any("no building" in v for v in problems.values())
