"""`prosumer-daemon identify` on the measured home fixture, and its input errors."""

import yaml
from typer.testing import CliRunner

from prosumer_daemon.cli import app

runner = CliRunner()
HOME = "tests/identification/data/leprince_blg_2_nov2021.csv"
MAPPING = {"time_column": "t", "separator": ",", "scale": {"Ps": 1000.0},
           "rooms": {"home2": {"t_room_c": "yTi", "phi_sh_kw": "Thm", "t_amb_c": "Ta",
                               "ghi_w_per_m2": "Ps"}}}


def test_identify_measured_home(tmp_path):
    mp = tmp_path / "map.yaml"
    mp.write_text(yaml.safe_dump(MAPPING))
    out = tmp_path / "params.yaml"
    res = runner.invoke(app, ["identify", "--history", HOME, "--mapping", str(mp),
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = yaml.safe_load(out.read_text())
    room = doc["rooms"][0]
    assert room["name"] == "home2" and 0.9 < room["model"]["a"] < 1.0
    assert room["fit"]["k_steps"] == 96
    assert room["fit"]["rmse_k_step_k"] < 0.65  # measured 0.47 K over the four weeks
    assert "96-step RMSE" in res.output


def test_identify_errors_name_the_problem(tmp_path):
    mp = tmp_path / "map.yaml"
    bad = dict(MAPPING, rooms={"home2": {"t_room_c": "yTi", "phi_sh_kw": "nope", "t_amb_c": "Ta"}})
    mp.write_text(yaml.safe_dump(bad))
    res = runner.invoke(app, ["identify", "--history", HOME, "--mapping", str(mp)])
    assert res.exit_code == 2 and "nope" in res.output
    mp.write_text(yaml.safe_dump(dict(MAPPING, colour="red")))
    res = runner.invoke(app, ["identify", "--history", HOME, "--mapping", str(mp)])
    assert res.exit_code == 2 and "colour" in res.output
