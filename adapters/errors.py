"""Adapter errors are the core's (``prosumer_daemon.errors``); re-exported here for adapters."""

from prosumer_daemon.errors import (
    DeviceError,
    DeviceTimeout,
    DeviceUnavailable,
    MapMismatch,
    StorageError,
    WrongUnitId,
)

__all__ = ["DeviceError", "DeviceTimeout", "DeviceUnavailable", "MapMismatch", "StorageError",
           "WrongUnitId"]
