"""Convex slack penalties, exact (for Clarabel) or piecewise-linear (for the HiGHS MILP).

The Huber function follows cvxpy's definition: H(x) = x² for |x| ≤ δ, 2δ|x| − δ² beyond.
Slacks are non-negative, so a PWL penalty is a sum of bounded *segment variables* with increasing
slopes (DESIGN §4: faster than max-of-lines); convexity makes the solver fill them in order.
The PWL form interpolates the exact penalty at its breakpoints and is never below it on [0, range].
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np


def huber_np(x: np.ndarray, delta: float) -> np.ndarray:
    """Exact Huber penalty of non-negative slacks (numpy), cvxpy's convention."""
    a = np.abs(np.asarray(x, float))
    return np.where(a <= delta, a**2, 2.0 * delta * a - delta**2)


def square_np(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, float) ** 2


@dataclass(frozen=True)
class PwlSpec:
    """Breakpoints of a PWL convex penalty on [0, ∞): widths of the bounded segments and the slope
    of every segment (the last one is unbounded)."""

    widths: tuple[float, ...]
    slopes: tuple[float, ...]

    @classmethod
    def huber(cls, delta: float, segments: int) -> PwlSpec:
        """Chords of x² on ``segments`` equal pieces of [0, δ], then the Huber slope 2δ."""
        xs = np.linspace(0.0, delta, segments + 1)
        slopes = tuple(float(xs[j] + xs[j + 1]) for j in range(segments)) + (2.0 * delta,)
        return cls(widths=tuple(float(w) for w in np.diff(xs)), slopes=slopes)

    @classmethod
    def square(cls, span: float, segments: int) -> PwlSpec:
        """Chords of x² on ``segments`` equal pieces of [0, span], then the tangent slope 2·span."""
        xs = np.linspace(0.0, span, segments + 1)
        slopes = tuple(float(xs[j] + xs[j + 1]) for j in range(segments)) + (2.0 * span,)
        return cls(widths=tuple(float(w) for w in np.diff(xs)), slopes=slopes)

    def value(self, x: np.ndarray) -> np.ndarray:
        """The PWL penalty evaluated in numpy (for tests and reports)."""
        x = np.asarray(x, float)
        out = np.zeros_like(x)
        rest = x.copy()
        for j, slope in enumerate(self.slopes):
            width = self.widths[j] if j < len(self.widths) else np.inf
            take = np.clip(rest, 0.0, width)
            out += slope * take
            rest = rest - take
        return out


class SlackPenalty:
    """A non-negative slack array of ``shape`` with its weighted penalty Σ c·φ(ε).

    ``weights`` (same shape, constant) multiplies the penalty elementwise (it carries w·Δτ).
    In PWL mode the slack is the sum of segment variables; in exact mode it is one variable and the
    penalty is cvxpy's huber/square.
    """

    def __init__(self, name: str, shape: tuple[int, ...], weights: np.ndarray, kind: str,
                 param: float, segments: int, pwl: bool):
        self.name = name
        self.kind = kind
        self.param = param
        self.weights = np.broadcast_to(np.asarray(weights, float), shape)
        self.constraints: list = []
        if pwl:
            spec = PwlSpec.huber(param, segments) if kind == "huber" else PwlSpec.square(
                param, segments)
            self.spec: PwlSpec | None = spec
            # one variable per segment keeps every expression 2-D (cvxpy's fast backend)
            self.segments = [
                cp.Variable(shape, name=f"{name}_seg{j}",
                            bounds=[0.0, spec.widths[j] if j < len(spec.widths) else None])
                for j in range(len(spec.slopes))
            ]
            self.slack = cp.sum(self.segments) if len(self.segments) > 1 else self.segments[0]
            self.cost = cp.sum([cp.sum(cp.multiply(sl * self.weights, seg))
                                for sl, seg in zip(spec.slopes, self.segments, strict=True)])
        else:
            self.spec = None
            self.segments = None
            self.slack = cp.Variable(shape, name=name, nonneg=True)
            f = cp.huber(self.slack, param) if kind == "huber" else cp.square(self.slack)
            self.cost = cp.sum(cp.multiply(self.weights, f))

    def slack_value(self) -> np.ndarray:
        v = self.slack.value
        return np.zeros(self.weights.shape) if v is None else np.maximum(np.asarray(v), 0.0)

    def exact_cost(self, slack: np.ndarray | None = None) -> float:
        """Σ c·φ(ε) with the exact φ at the given (default: solved) slack values."""
        s = self.slack_value() if slack is None else slack
        f = huber_np(s, self.param) if self.kind == "huber" else square_np(s)
        return float(np.sum(self.weights * f))
