"""The optimisation time grid: N steps of (possibly) different lengths, each a whole number of base
steps. Pure; no IO.

Index conventions used throughout the optimisation: step k runs from boundary k to boundary k+1;
states live on boundaries 0..N, inputs on steps 0..N-1.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import numpy as np

from prosumer_daemon.errors import ConfigError

QUARTER_HOUR = timedelta(minutes=15)
"""The base step of every 15-min series and the cycle period (DESIGN §1)."""



def iso_utc(t: datetime) -> str:
    """``t`` as ISO 8601 in UTC with a ``Z`` (the form of every message and record)."""
    return t.astimezone(UTC).isoformat().replace("+00:00", "Z")


DEFAULT_STEPS_MIN: tuple[int, ...] = (15,) * 4 + (30,) * 12 + (60,) * 17
UNIFORM_STEPS_MIN: tuple[int, ...] = (15,) * 96


@dataclass(frozen=True)
class TimeGrid:
    """Step lengths in minutes over a base step of ``base_min`` minutes."""

    step_minutes: tuple[int, ...]
    base_min: int = 15

    def __post_init__(self) -> None:
        if not self.step_minutes:
            raise ConfigError("time grid has no steps")
        for i, m in enumerate(self.step_minutes):
            if m <= 0 or m % self.base_min:
                raise ConfigError(
                    f"time grid step {i} is {m} min: not a positive multiple of {self.base_min}")

    @classmethod
    def inequidistant(cls) -> TimeGrid:
        return cls(DEFAULT_STEPS_MIN)

    @classmethod
    def uniform(cls, n: int = 96, minutes: int = 15) -> TimeGrid:
        return cls((minutes,) * n)

    @property
    def n(self) -> int:
        return len(self.step_minutes)

    @property
    def substeps(self) -> np.ndarray:
        """Base steps per grid step (m_k)."""
        return np.array([m // self.base_min for m in self.step_minutes], dtype=int)

    @property
    def n_base(self) -> int:
        """Base steps the grid covers."""
        return int(self.substeps.sum())

    @property
    def dt_h(self) -> np.ndarray:
        return np.array(self.step_minutes, dtype=float) / 60.0

    @property
    def horizon_h(self) -> float:
        return float(self.dt_h.sum())

    @property
    def base_offsets(self) -> np.ndarray:
        """Index of the first base step of each grid step, plus the end (length N+1)."""
        return np.concatenate([[0], np.cumsum(self.substeps)])

    @property
    def boundary_h(self) -> np.ndarray:
        """Hours from t0 at each boundary 0..N."""
        return np.concatenate([[0.0], np.cumsum(self.dt_h)])

    def starts(self, t0_utc: datetime) -> list[datetime]:
        return [t0_utc + timedelta(hours=float(h)) for h in self.boundary_h[:-1]]

    def boundaries(self, t0_utc: datetime) -> list[datetime]:
        return [t0_utc + timedelta(hours=float(h)) for h in self.boundary_h]

    def mean_over_steps(self, base_values: np.ndarray) -> np.ndarray:
        """Average a base-grid series over each grid step (energy-preserving for powers)."""
        v = np.asarray(base_values, dtype=float)[: self.n_base]
        if len(v) < self.n_base:
            raise ValueError(f"series has {len(v)} base steps, grid needs {self.n_base}")
        off = self.base_offsets
        sums = np.add.reduceat(v, off[:-1])
        return sums / self.substeps

    def sum_over_steps(self, base_values: np.ndarray) -> np.ndarray:
        """Sum a base-grid series over each grid step (for per-step quantities such as litres)."""
        return self.mean_over_steps(base_values) * self.substeps

    def min_over_steps(self, base_values: np.ndarray) -> np.ndarray:
        v = np.asarray(base_values, dtype=float)[: self.n_base]
        return np.minimum.reduceat(v, self.base_offsets[:-1])

    def base_to_boundary(self, base_boundary_values: np.ndarray) -> np.ndarray:
        """Pick base-boundary values (length n_base+1) at the grid boundaries (length N+1)."""
        return np.asarray(base_boundary_values)[self.base_offsets]
