"""The project's exception hierarchy; library errors are translated with ``raise … from``.

::

    ProsumerError
    ├── ConfigError            a configuration file or value is invalid (carries every problem)
    ├── InputError             a measurement, forecast or message is unusable
    ├── DataError              a data file (scenario, history) is missing or malformed
    ├── SolveError             the optimiser returned no usable plan; callers fall back
    │   ├── SolverTimeout      the time limit passed without an incumbent
    │   └── SolverFailed       the solver reported an error, infeasibility or a non-finite answer
    ├── DeviceError            a field device (PLC, inverter) refused or failed an operation
    │   └── DeviceUnavailable  no connection (refused, lost); the next call reconnects
    │       └── DeviceTimeout  connected, but no answer in time (a frozen peer)
    └── StorageError           a database operation failed; ``kind``: disk_full, read_only,
                               unavailable or error

Per-point device problems (out of range, bad status, read-back mismatch) are not exceptions but
``PointStatus(ok=False)`` entries (``prosumer_daemon.ports``).
"""

from __future__ import annotations


class ProsumerError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(ProsumerError):
    """Invalid configuration; ``problems`` lists every ``(path, message)`` found."""

    def __init__(self, message: str, problems: list[tuple[str, str]] | None = None):
        super().__init__(message)
        self.problems = problems or []


class InputError(ProsumerError):
    """A measurement, forecast or message that cannot be used as given."""


class DataError(ProsumerError):
    """A data file is missing or malformed."""


class SolveError(ProsumerError):
    """No usable plan; ``report`` is the SolveReport of the failed attempt when there is one."""

    def __init__(self, message: str, report=None):
        super().__init__(message)
        self.report = report


class SolverTimeout(SolveError):
    """Time limit reached without a feasible incumbent."""


class SolverFailed(SolveError):
    """The solver failed, or reported the problem infeasible or unbounded."""


class DeviceError(ProsumerError):
    """A field device failed an operation; ``device`` names it."""

    def __init__(self, message: str, device: str = ""):
        super().__init__(message)
        self.device = device


class DeviceUnavailable(DeviceError):
    """The device cannot be reached (connect refused, connection lost); retried on the next call."""


class DeviceTimeout(DeviceUnavailable):
    """The device did not answer within the configured timeout."""


class MapMismatch(DeviceError):
    """The point map does not match the device (node missing, wrong DataType, not writable,
    registers not readable); ``problems`` has one line per point."""

    def __init__(self, message: str, device: str = "", problems: tuple[str, ...] = ()):
        super().__init__(message, device)
        self.problems = tuple(problems)


class WrongUnitId(DeviceError):
    """A Modbus gateway or server is up but does not answer the configured unit id."""


STORAGE_KINDS = ("disk_full", "read_only", "unavailable", "error")


class StorageError(ProsumerError):
    """A database operation failed; ``kind`` classifies it, ``operation`` names what was tried.
    Messages never contain a password."""

    def __init__(self, message: str, kind: str = "error", operation: str = ""):
        super().__init__(message)
        self.kind = kind if kind in STORAGE_KINDS else "error"
        self.operation = operation


class StateUnreadable(ProsumerError):
    """A saved state document could not be read; it was moved to ``set_aside`` (None: it could
    not be moved either)."""

    def __init__(self, message: str, set_aside: str | None = None):
        super().__init__(message)
        self.set_aside = set_aside
