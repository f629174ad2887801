"""Fallback ladder: a table of cycles, each transition logged once, recovery logged once."""

import pytest
from structlog.testing import capture_logs

from prosumer_daemon.runtime.fallback import CycleHealth, FallbackLadder, Level, choose

OK = CycleHealth(True, True, True, True)


def h(mpc=True, prev=True, rules=True, dev=True, detail=""):
    return CycleHealth(mpc, prev, rules, dev, detail)


@pytest.mark.parametrize("health, level", [
    (h(), Level.MPC),
    (h(mpc=False), Level.PREVIOUS_PLAN),
    (h(mpc=False, prev=False), Level.RULES),
    (h(mpc=False, prev=False, rules=False), Level.RELEASE),
    (h(dev=False), Level.RELEASE),
    (h(prev=False, rules=False), Level.MPC),
])
def test_choose(health, level):
    assert choose(health)[0] is level


CYCLES = [  # (health, expected level, logged transition or None)
    (h(), "mpc", None),
    (h(), "mpc", None),
    (h(mpc=False, detail="solver timeout"), "previous_plan", ("mpc", "previous_plan")),
    (h(mpc=False), "previous_plan", None),
    (h(mpc=False, prev=False), "rules", ("previous_plan", "rules")),
    (h(mpc=False, prev=False), "rules", None),
    (h(mpc=False, prev=False, rules=False), "release", ("rules", "release")),
    (h(dev=False), "release", None),
    (h(mpc=False, prev=False), "rules", ("release", "rules")),
    (h(), "mpc", ("rules", "mpc")),
    (h(), "mpc", None),
]


def test_table_of_cycles_logs_each_transition_once():
    ladder = FallbackLadder()
    with capture_logs() as logs:
        for i, (health, level, transition) in enumerate(CYCLES):
            before = len(logs)
            d = ladder.step(health)
            assert d.level.value == level, i
            assert d.changed is (transition is not None)
            assert d.writes is (level != "release")
            new = logs[before:]
            if transition is None:
                assert new == [], i
            else:
                assert len(new) == 1 and new[0]["event"] == "fallback"
                assert (new[0]["from_level"], new[0]["to_level"]) == transition
    assert sum(1 for e in logs if e["event"] == "fallback") == 5
    first = logs[0]
    assert first["log_level"] == "warning" and "solver timeout" in first["reason"]
    recovery = logs[-1]
    assert recovery["log_level"] == "info" and recovery["reason"].startswith("recovered")


def test_reason_lists_what_failed():
    d = FallbackLadder().step(h(mpc=False, prev=False, rules=False))
    assert "MPC plan failed" in d.reason and "rule-based controller failed" in d.reason
