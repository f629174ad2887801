"""The emulated DSO against the file channel and the FlexService: requests sampled inside the
envelope are accepted, outside ones rejected with the reason the envelope predicts."""

from datetime import timedelta

from adapters.dso.files import FileChannel
from prosumer_daemon.domain.params import FlexParams
from prosumer_daemon.flex.pump import publish_envelope, pump
from prosumer_daemon.flex.service import FlexService
from prosumer_daemon.simulation.dso_folder import FileDso
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope


def test_emulated_dso_round_trip(tmp_path):
    chan = FileChannel(tmp_path, settle_s=0.0)
    svc = FlexService("ch-umar", FlexParams(min_lead_time_min=15))
    dso = FileDso(tmp_path, seed=4, inside_share=0.5)
    for k in range(12):
        now = T0 + timedelta(minutes=15 * k)
        env = make_envelope(t0=now)
        svc.publish(env)
        publish_envelope(chan, svc, env)
        dso.step(now)
        pump(chan, svc, now)
    dso.step(T0 + timedelta(hours=3))
    report = dso.ledger.check()
    assert report["sent"] >= 8
    assert report["answered"] == report["sent"]
    assert report["as_expected"] == report["sent"], report["requests"]
    expects = {r["expect"] for r in report["requests"]}
    assert "ACCEPTED" in expects and expects - {"ACCEPTED"}


def test_scripted_requests(tmp_path):
    chan = FileChannel(tmp_path, settle_s=0.0)
    svc = FlexService("ch-umar", FlexParams(min_lead_time_min=15))
    start = T0 + timedelta(hours=2)
    script = [{"window_start": start.isoformat(),
               "window_end": (start + timedelta(hours=1)).isoformat(), "power_kw": 1.0},
              {"window_start": start.isoformat(),
               "window_end": (start + timedelta(hours=1)).isoformat(), "power_kw": 99.0,
               "expect": "POWER_LIMIT"}]
    dso = FileDso(tmp_path, script=script)
    env = make_envelope(t0=T0)
    svc.publish(env)
    publish_envelope(chan, svc, env)
    dso.step(T0)
    pump(chan, svc, T0)
    dso.step(T0 + timedelta(minutes=1))
    rep = dso.ledger.check()
    assert rep["sent"] == 2 and rep["as_expected"] == 2, rep
