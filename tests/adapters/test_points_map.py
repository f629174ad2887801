"""The point-map schema and the example maps."""

from pathlib import Path

import pytest

from adapters.points import load_point_map, parse_point_map
from prosumer_daemon.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


MPC_SETPOINTS = {"phi_sh_272_kw", "phi_sh_273_kw", "phi_sh_274_kw", "p_sh_kw", "dhw_on",
                 "p_dhw_kw", "p_bat_kw", "p_ev_kw", "p_pv_limit_kw"}


def test_examples_cover_every_setpoint(opcua_map, modbus_map):
    writable = {n for m in (opcua_map, modbus_map) for n, p in m.points.items() if p.writable}
    assert writable >= MPC_SETPOINTS | {"heartbeat", "valid_until_epoch_s"}
    for m in (opcua_map, modbus_map):
        assert {"heartbeat", "valid_until_epoch_s"} <= set(m.points)
        assert any(not p.writable for p in m.points.values())  # measurements / read-back
    assert opcua_map.device.namespace_uri == "urn:BeckhoffAutomation:Ua:PLC1"


def test_errors_name_yaml_path_line_and_value(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("device:\n  name: x\n  protocol: modbus\n  host: h\n  port: 502\n"
                 "points:\n  a:\n    address: 1\n    type: FLOAT99\n"
                 "  b:\n    address: 2\n    type: INT\n    colour: red\n")
    with pytest.raises(ConfigError) as exc:
        load_point_map(f)
    text = str(exc.value)
    assert "points.a.type (line 9)" in text and "FLOAT99" in text
    assert "points.b.colour (line 13): unknown key" in text and "red" in text


def test_node_with_namespace_index_and_overlaps_refused():
    base = {"device": {"name": "p", "protocol": "opcua", "endpoint": "opc.tcp://h:4840",
                       "namespace_uri": "urn:x"}}
    with pytest.raises(ConfigError, match="without ns="):
        parse_point_map(base | {"points": {"a": {"node": "ns=4;s=MAIN.a", "type": "REAL"}}})
    mb = {"device": {"name": "m", "protocol": "modbus", "host": "h", "port": 502}}
    with pytest.raises(ConfigError, match="overlap at register 11"):
        parse_point_map(mb | {"points": {"a": {"address": 10, "type": "float32"},
                                         "b": {"address": 11, "type": "uint16"}}})
    with pytest.raises(ConfigError, match="password"):
        parse_point_map(base | {"device": base["device"] | {"security": {"password": "x"}},
                                "points": {"a": {"node": "s=a", "type": "BOOL"}}})
