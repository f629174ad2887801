"""Guard: clamp, rate limit, deadband, non-finite refusal, heartbeat; a hypothesis property."""

import math
from datetime import UTC, datetime, timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prosumer_daemon.domain.plan import Setpoints
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.runtime.guard import HEARTBEAT_MOD, Guard, limits_from_site

T0 = datetime(2021, 11, 1, 12, 0, tzinfo=UTC)
LIMITS = {"phi_sh_272_kw": (0.0, 2.0), "phi_sh_273_kw": (0.0, 2.0), "p_sh_kw": (0.0, 1.5),
          "p_dhw_kw": (0.0, 1.2), "p_bat_kw": (-5.0, 5.0), "p_ev_kw": (-7.0, 7.0),
          "p_pv_limit_kw": (0.0, 8.5)}
RATES = {"p_bat_kw": 2.0, "p_ev_kw": 3.0, "phi_sh_272_kw": 1.0, "phi_sh_273_kw": 1.0,
         "p_pv_limit_kw": 4.0}
BANDS = {"p_bat_kw": 0.1, "p_ev_kw": 0.2, "phi_sh_272_kw": 0.05}
NUMERIC = [*LIMITS]


def sp(phi=(0.5, 0.5), p_sh=0.3, dhw=False, p_dhw=0.0, bat=0.0, ev=0.0, pv=None):
    return Setpoints(phi_sh_kw={"272": phi[0], "273": phi[1]}, p_sh_kw=p_sh, dhw_on=dhw,
                     p_dhw_kw=p_dhw, p_bat_kw=bat, p_ev_kw=ev, p_pv_limit_kw=pv,
                     valid_from_utc=T0, valid_until_utc=T0 + timedelta(minutes=20))


def guard():
    return Guard(LIMITS, RATES, BANDS)


def test_first_cycle_names_and_types():
    r = guard().apply(sp(bat=1.0))
    assert set(r.values) == {*LIMITS, "dhw_on", "heartbeat", "valid_until_epoch_s"}
    assert r.values["p_bat_kw"] == 1.0 and r.values["dhw_on"] is False
    assert r.values["heartbeat"] == 1
    assert r.values["valid_until_epoch_s"] == int((T0 + timedelta(minutes=20)).timestamp())
    assert r.values["p_pv_limit_kw"] == 8.5  # None = no limit = the inverter's maximum
    assert r.adjustments == []


def test_clamp_and_report():
    r = guard().apply(sp(bat=12.0, ev=-100.0))
    assert r.values["p_bat_kw"] == 5.0 and r.values["p_ev_kw"] == -7.0
    assert any(a.startswith("p_bat_kw: 12 outside [-5, 5] -> 5") for a in r.adjustments)


def test_rate_limit_against_previous():
    g = guard()
    g.step(sp(bat=0.0))
    r = g.step(sp(bat=5.0))
    assert r.values["p_bat_kw"] == 2.0
    assert any("rate limit" in a for a in r.adjustments)
    assert g.step(sp(bat=5.0)).values["p_bat_kw"] == 4.0


def test_deadband_keeps_previous_but_not_on_a_limit():
    g = guard()
    g.step(sp(bat=1.0))
    r = g.step(sp(bat=1.05))
    assert r.values["p_bat_kw"] == 1.0 and any("deadband" in a for a in r.adjustments)
    prev = dict(r.values, phi_sh_272_kw=0.02)
    assert g.apply(sp(phi=(0.0, 0.5)), prev).values["phi_sh_272_kw"] == 0.0  # off goes off


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_uses_previous_or_default(bad):
    g = guard()
    r = g.apply(sp(bat=bad, pv=bad))
    assert r.values["p_bat_kw"] == 0.0 and r.values["p_pv_limit_kw"] == 8.5
    assert any("refused non-finite" in a and "safe default" in a for a in r.adjustments)
    r2 = g.apply(sp(bat=bad), {**r.values, "p_bat_kw": 1.5})
    assert r2.values["p_bat_kw"] == 1.5
    assert any("previous value 1.5" in a for a in r2.adjustments)


def test_missing_room_and_point_without_limits():
    g = Guard({k: v for k, v in LIMITS.items() if k != "p_ev_kw"})
    r = g.apply(Setpoints({"272": 1.0}, 0.3, True, 1.2, 0.0, 3.0, None, T0, T0))
    assert r.values["phi_sh_273_kw"] == 0.0 and r.values["p_ev_kw"] == 0.0
    assert any("phi_sh_273_kw: missing" in a for a in r.adjustments)
    assert any("p_ev_kw: no limits configured" in a for a in r.adjustments)


def test_pv_limit_point_is_optional():
    g = Guard({k: v for k, v in LIMITS.items() if k != "p_pv_limit_kw"})
    assert "p_pv_limit_kw" not in g.apply(sp()).values
    r = g.apply(sp(pv=3.0))
    assert "p_pv_limit_kw" not in r.values and "curtailment request ignored" in r.adjustments[0]


def test_heartbeat_wraps():
    r = guard().apply(sp(), {"heartbeat": HEARTBEAT_MOD - 1})
    assert r.values["heartbeat"] == 0


def test_previous_outside_limits_jumps_in():
    r = guard().apply(sp(bat=4.0), {"p_bat_kw": 9.0})
    assert r.values["p_bat_kw"] == 5.0


def test_bad_configuration_rejected():
    with pytest.raises(ConfigError) as e:
        Guard({"p_bat_kw": (5.0, -5.0)}, {"p_ev_kw": 0.0}, {"p_bat_kw": math.nan})
    assert len(e.value.problems) == 3
    with pytest.raises(ConfigError, match="could never move"):
        Guard(LIMITS, {"p_bat_kw": 0.1}, {"p_bat_kw": 0.5})


def test_naive_lease_is_an_input_error():
    from prosumer_daemon.errors import InputError
    bad = Setpoints({}, 0, False, 0, 0, 0, None, T0, datetime(2021, 1, 1))
    with pytest.raises(InputError):
        guard().apply(bad)


def test_limits_from_site():
    from tests.support.factories import site
    s = site(2)
    lim = limits_from_site(s, p_pv_max_kw=8.5)
    assert lim["p_bat_kw"] == (-s.battery.p_ds_max_kw, s.battery.p_ch_max_kw)
    assert {k for k in lim if k.startswith("phi_sh_")} == {f"phi_sh_{r}_kw" for r in s.room_names}


anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                     st.floats(-1e6, 1e6), st.sampled_from([1e308, -1e308, 0.0]))
setpoints = st.builds(
    lambda a, b, c, d, e, f, g, dhw: sp(phi=(a, b), p_sh=c, p_dhw=d, bat=e, ev=f, pv=g, dhw=dhw),
    anything, anything, anything, anything, anything, anything,
    st.one_of(st.none(), anything), st.booleans())


@settings(max_examples=200, deadline=None)
@given(st.lists(setpoints, min_size=1, max_size=6))
def test_property_limits_rate_heartbeat(seq):
    g = guard()
    prev = None
    for s in seq:
        r = g.step(s)
        for p in NUMERIC:
            v = r.values[p]
            lo, hi = LIMITS[p]
            assert math.isfinite(v) and lo <= v <= hi, (p, v)
            if prev is not None and p in RATES:
                assert abs(v - prev[p]) <= RATES[p] + 1e-9, (p, prev[p], v)
        if prev is not None:
            assert r.values["heartbeat"] == (prev["heartbeat"] + 1) % HEARTBEAT_MOD
        prev = r.values


def test_grid_target_mode_points_carry_the_window_target():
    from dataclasses import replace

    g = Guard({**LIMITS, "p_flex_target_kw": (-12.0, 14.0)}, RATES, BANDS)
    out = g.apply(sp()).values
    assert out["flex_target_enable"] is False and out["p_flex_target_kw"] == 0.0
    inside = g.apply(replace(sp(), p_flex_target_kw=3.5)).values
    assert inside["flex_target_enable"] is True and inside["p_flex_target_kw"] == 3.5
    wild = g.apply(replace(sp(), p_flex_target_kw=40.0))
    assert wild.values["p_flex_target_kw"] == 14.0
    bad = g.apply(replace(sp(), p_flex_target_kw=math.nan))
    assert bad.values["flex_target_enable"] is False and "non-finite" in bad.adjustments[0]
    assert "p_flex_target_kw" not in guard().apply(sp()).values  # an inverter without the mode


def test_grid_limit_mode_points_carry_the_caps():
    from dataclasses import replace

    caps = {"p_import_cap_kw": (0.0, 25.0), "p_export_cap_kw": (0.0, 25.0)}
    g = Guard({**LIMITS, **caps}, RATES, BANDS)
    out = g.apply(sp()).values
    assert out["grid_limit_enable"] is False and out["p_import_cap_kw"] == 25.0
    inside = g.apply(replace(sp(), p_import_cap_kw=2.0)).values
    assert inside["grid_limit_enable"] is True and inside["p_import_cap_kw"] == 2.0
    assert inside["p_export_cap_kw"] == 25.0  # no export cap: the point's maximum
    bad = g.apply(replace(sp(), p_import_cap_kw=math.nan))
    assert bad.values["grid_limit_enable"] is False and "non-finite" in bad.adjustments[0]
    assert g.apply(replace(sp(), p_export_cap_kw=-3.0)).values["p_export_cap_kw"] == 0.0
    assert "grid_limit_enable" not in guard().apply(sp()).values  # an inverter without it


def test_the_self_consumption_switch_is_written_only_where_a_device_has_it():
    from dataclasses import replace

    on = replace(sp(), battery_self_consumption=True)
    assert "battery_self_consumption" not in guard().apply(on).values
    g = Guard(LIMITS, switches=frozenset({"battery_self_consumption"}))
    assert g.apply(on).values["battery_self_consumption"] is True
    assert g.apply(sp()).values["battery_self_consumption"] is False  # the MPC takes it back
