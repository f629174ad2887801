"""The SQL adapters raise the core's ``StorageError`` (``prosumer_daemon.errors``); kinds:
``disk_full``, ``read_only``, ``unavailable``, ``error``. Messages pass ``connection.redact``."""

from prosumer_daemon.errors import STORAGE_KINDS as KINDS
from prosumer_daemon.errors import StorageError

__all__ = ["KINDS", "StorageError"]
