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


def load_cost(mass, time, work, *, weights=WEIGHTS, norm: Normalisation = NORMALISATION):
    """wᵀP_load (paper Eq. 10) for a loading of mass [kg], time [s], work [J].

    Works elementwise on floats and NumPy arrays.
    """
    import numpy as np

    m = np.maximum(mass, norm.M_min)
    return weights[0] * norm.M0 / m + weights[1] * time / norm.T0 + weights[2] * work / norm.W0
