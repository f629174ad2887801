"""OpcUaDevice against a real asyncua server on 127.0.0.1 (adapters.sim.SimOpcUaServer)."""

import time
from pathlib import Path

import pytest
from asyncua import ua

from adapters.errors import DeviceError, DeviceTimeout, DeviceUnavailable
from adapters.opcua.device import OpcUaDevice
from adapters.sim.plc_servers import SimOpcUaServer, make_certificate

ROOT = Path(__file__).resolve().parents[2]


SETPOINTS = {"phi_sh_272_kw": 1.1, "phi_sh_273_kw": 0.3, "phi_sh_274_kw": 0.0, "p_sh_kw": 0.35,
             "dhw_on": True, "p_dhw_kw": 1.2, "heartbeat": 42,
             "valid_until_epoch_s": 1_767_225_600}
OTHER = ("urn:other:first", "urn:other:second", "urn:other:third", "urn:other:fourth")


def _plain(pmap):
    return pmap.without_security()


@pytest.mark.asyncio
async def test_writes_land_typed_without_timestamps_and_ns_by_uri(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map), other_namespaces=OTHER) as sim:
        assert sim.namespace_index == 6  # not the 4 a TwinCAT guess would give
        dev = OpcUaDevice(sim.point_map)
        result = await dev.write(SETPOINTS)
        assert result.ok and result.verified, result
        assert sim.values["phi_sh_272_kw"] == pytest.approx(1.1)
        assert sim.values["dhw_on"] is True and sim.values["heartbeat"] == 42
        dv = sim.last_written["phi_sh_272_kw"]
        assert dv.Value.VariantType == ua.VariantType.Float
        assert dv.SourceTimestamp is None
        assert sim.last_written["valid_until_epoch_s"].Value.VariantType == ua.VariantType.UInt32
        assert sim.last_written["dhw_on"].Value.VariantType == ua.VariantType.Boolean
        # REAL compared as float32: 1.1 is not exactly representable, still verified
        assert result.statuses[0].value == pytest.approx(1.1, rel=1e-6)
        await sim.set("p_sh_meas_kw", 1.234)  # INT in W, scale 0.001
        got = await dev.read(["p_sh_meas_kw", "nope"])
        assert got["p_sh_meas_kw"].value == pytest.approx(1.234) and not got["nope"].ok
        await dev.close()


@pytest.mark.asyncio
async def test_read_back_mismatch_detected(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map)) as sim:
        await sim.override("p_dhw_kw", 0.5)  # the PLC's logic keeps its own value
        dev = OpcUaDevice(sim.point_map)
        result = await dev.write(SETPOINTS)
        by = {s.point: s for s in result.statuses}
        assert not result.verified
        assert not by["p_dhw_kw"].ok and "mismatch" in by["p_dhw_kw"].error
        assert by["p_dhw_kw"].value == pytest.approx(0.5)
        assert by["p_sh_kw"].ok
        await dev.close()


@pytest.mark.asyncio
async def test_out_of_range_refused_per_point(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map)) as sim:
        dev = OpcUaDevice(sim.point_map)
        result = await dev.write({"phi_sh_272_kw": 2.5, "p_sh_kw": 1.0, "t_dhw_c": 50.0,
                                  "heartbeat": -1})
        by = {s.point: s for s in result.statuses}
        assert "out of range [0.0, 2.0]" in by["phi_sh_272_kw"].error
        assert "read-only" in by["t_dhw_c"].error and "out of range" in by["heartbeat"].error
        assert by["p_sh_kw"].ok and sim.values["p_sh_kw"] == pytest.approx(1.0)
        assert sim.values["phi_sh_272_kw"] == 0.0
        await dev.close()


@pytest.mark.asyncio
async def test_killed_server_fails_typed_then_reconnects(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map), other_namespaces=OTHER[:1]) as sim:
        dev = OpcUaDevice(sim.point_map.with_device(timeout_s=1.0, connect_timeout_s=1.5))
        assert (await dev.write({"heartbeat": 1})).ok
        await sim.kill()
        with pytest.raises(DeviceUnavailable):
            await dev.write({"heartbeat": 2})
        with pytest.raises(DeviceUnavailable):  # still down: connect refused, quickly
            await dev.write({"heartbeat": 2})
        await sim.restart()
        result = await dev.write({"heartbeat": 3})
        assert result.ok and sim.values["heartbeat"] == 3
        await dev.close()


@pytest.mark.asyncio
async def test_frozen_server_detected_within_timeout(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map)) as sim:
        dev = OpcUaDevice(sim.point_map.with_device(timeout_s=1.0, connect_timeout_s=1.5))
        assert (await dev.write({"heartbeat": 1})).ok
        sim.freeze()
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout):
            await dev.write({"heartbeat": 2})
        assert time.monotonic() - t0 < 2.0
        sim.thaw()
        result = await dev.write({"heartbeat": 3})
        assert result.ok and sim.values["heartbeat"] == 3
        await dev.close()


def _secure_map(sim, cert, key, pw_env="PLC_PW"):
    sec = sim.point_map.device.security.model_copy(update={
        "policy": "Basic256Sha256", "mode": "SignAndEncrypt", "certificate": cert,
        "private_key": key, "application_uri": "urn:test:client", "username": "daemon",
        "username_env": None, "password_env": pw_env})
    return sim.point_map.with_device(security=sec, timeout_s=2.0, connect_timeout_s=4.0)


@pytest.mark.asyncio
async def test_sign_and_encrypt_with_user_password(opcua_map, tmp_path, caplog):
    cert, key = make_certificate(tmp_path / "client", "client", "urn:test:client", True)
    async with SimOpcUaServer(_plain(opcua_map), secure=True, pki=tmp_path / "server",
                              users={"daemon": "s3cret-pw"}, trusted=(cert,)) as sim:
        dev = OpcUaDevice(_secure_map(sim, cert, key), env={"PLC_PW": "s3cret-pw"})
        result = await dev.write({"heartbeat": 5, "dhw_on": True})
        assert result.ok
        assert sim.values["heartbeat"] == 5
        await dev.close()
        wrong = OpcUaDevice(_secure_map(sim, cert, key), env={"PLC_PW": "wrong"})
        with pytest.raises(DeviceError, match="BadUserAccessDenied"):
            await wrong.write({"heartbeat": 6})
        assert "s3cret-pw" not in caplog.text


@pytest.mark.asyncio
async def test_untrusted_client_certificate_rejected(opcua_map, tmp_path):
    async with SimOpcUaServer(_plain(opcua_map), secure=True, pki=tmp_path / "server",
                              users={"daemon": "pw"}) as sim:
        cert, key = make_certificate(tmp_path / "client", "client", "urn:test:client", True)
        dev = OpcUaDevice(_secure_map(sim, cert, key), env={"PLC_PW": "pw"})
        with pytest.raises(DeviceError, match="BadCertificateUntrusted") as exc:
            await dev.write({"heartbeat": 1})
        assert not isinstance(exc.value, DeviceUnavailable)
        assert sim.values["heartbeat"] == 0
        await dev.close()
