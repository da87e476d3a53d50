"""The reference ("paper") scenario of SPEC §2: map, receiver, dig region, weights."""

from __future__ import annotations

import math
from dataclasses import dataclass

from wlplan.models.errors import InputError


@dataclass(frozen=True)
class Region:
    """Axis-aligned dig region in the world frame, metres."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def __post_init__(self) -> None:
        vals = (self.x_min, self.x_max, self.y_min, self.y_max)
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"dig region must be finite, got {vals}")
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise InputError(
                f"dig region is empty: x {self.x_min}..{self.x_max}, y {self.y_min}..{self.y_max}"
            )

    def contains(self, x, y):
        """Elementwise test, works on floats and arrays."""
        return (x >= self.x_min) & (x <= self.x_max) & (y >= self.y_min) & (y <= self.y_max)


# Reference scenario, SPEC §2 / paper §5.
RECEIVER_POSE = (-12.0, -3.0, math.radians(-30.0))  # (x m, y m, θ rad) of the dump point
DIG_REGION = Region(-5.0, 8.0, 0.0, 6.0)
MAP_X = (-16.0, 16.0)  # m, outer edges of the reference map
MAP_Y = (-6.0, 12.0)  # m
HORIZON = 15  # loading cycles N
WEIGHTS = (2.0, 1.0, 1.0)  # w on P = [M0/M, T/T0, W/W0]
DUMP_TIME = 5.0  # s per cycle, no work (paper §4.3)


@dataclass(frozen=True)
class Normalisation:
    """Characteristic values M0, T0, W0 of the performance vector P (paper Eq. 1).

    Defaults are the paper's per-cycle magnitudes for 15 greedy cycles
    (64.4 t, 694 s, 15.5 MJ over 15 cycles), so each term of P is ≈ 1 for a
    typical full cycle and w = [2, 1, 1] weighs production against time + energy
    equally, as the paper intends.
    """

    M0: float = 64_400.0 / 15  # kg
    T0: float = 694.0 / 15  # s
    W0: float = 15.5e6 / 15  # J
    M_min: float = 50.0  # kg; M0/M is capped at M0/M_min so an empty bucket is finite

    def __post_init__(self) -> None:
        for name in ("M0", "T0", "W0", "M_min"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"normalisation {name} must be positive and finite, got {v}")


NORMALISATION = Normalisation()


# The objective in its two forms. load_cost is wᵀP for one mass, time and work: a
# loading's (Eq. 10), or a whole cycle's with the V-turn and dump times and works added
# in. performance is P per subtask over a batch, the form the search sums and weighs
# (Eq. Q). They agree to rounding (a test pins it); each keeps its own order of
# operations, because the stored objectives and the search's tie-breaks depend on the
# last bits.


def load_cost(mass, time, work, *, weights=WEIGHTS, norm: Normalisation = NORMALISATION):
    """wᵀP (paper Eqs. 1, 10) for a mass [kg], time [s] and work [J].

    Works elementwise on floats and NumPy arrays.
    """
    import numpy as np

    m = np.maximum(mass, norm.M_min)
    return weights[0] * norm.M0 / m + weights[1] * time / norm.T0 + weights[2] * work / norm.W0


def performance(load, vturn, norm: Normalisation = NORMALISATION) -> dict:
    """P per subtask, each [I, 3] (paper Eq. 1), of loadings ``load`` [I, 3] (M kg, T s,
    W J) and V-turns ``vturn`` [I, 4] (t1 s, w1 J, t2 s, w2 J): load, V-turn-1, V-turn-2
    and dump (no mass, :data:`DUMP_TIME`, no work)."""
    import numpy as np

    m = np.maximum(load[:, 0], norm.M_min)
    zero = np.zeros(len(load))
    return {
        "load": np.column_stack([norm.M0 / m, load[:, 1] / norm.T0, load[:, 2] / norm.W0]),
        "vturn1": np.column_stack([zero, vturn[:, 0] / norm.T0, vturn[:, 1] / norm.W0]),
        "vturn2": np.column_stack([zero, vturn[:, 2] / norm.T0, vturn[:, 3] / norm.W0]),
        "dump": np.column_stack([zero, zero + DUMP_TIME / norm.T0, zero]),
    }
