"""Fixtures shared by the adapter tests: the example point maps."""

from pathlib import Path

import pytest

from adapters.points import load_point_map

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def opcua_map():
    return load_point_map(ROOT / "config/points/plc-opcua.example.yaml")


@pytest.fixture
def modbus_map():
    return load_point_map(ROOT / "config/points/inverter-modbus.example.yaml")
