"""The project's exception hierarchy; library errors are translated with ``raise … from``.

::

    ProsumerError
    ├── ConfigError            a configuration file or value is invalid (carries every problem)
    ├── InputError             a measurement, forecast or message is unusable
    ├── DataError              a data file (scenario, history) is missing or malformed
    └── SolveError             the optimiser returned no usable plan; callers fall back
        ├── SolverTimeout      the time limit passed without an incumbent
        └── SolverFailed       the solver reported an error, infeasibility or a non-finite answer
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
