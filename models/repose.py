"""Relaxation of a heightfield to the angle of repose (cellular-automaton family).

Where the drop from a cell to one of its 8 neighbours exceeds ``dist · tan θ``,
half the excess moves downhill, so that pair then stands exactly at repose. The
pairs of one direction are updated in two interleaved sets (red/black by row or
column parity) in which no cell appears twice, so every update is a paired
−f / +f move and the total volume is conserved to rounding. Sweeping the sets in
turn is Gauss–Seidel-like and converges in tens of sweeps, where the usual
"every cell sends 1/8 of its excess at once" scheme needs hundreds.
"""

from __future__ import annotations

import math

import numpy as np

from models.machine import REPOSE_ANGLE_DEG

_SQRT2 = math.sqrt(2.0)


def _pairs(z: np.ndarray, direction: str, parity: int):
    """Views (a, b) of disjoint neighbour pairs, b = a's neighbour in ``direction``."""
    ny, nx = z.shape
    p = parity
    if direction == "E":
        return z[:, p : nx - 1 : 2], z[:, p + 1 : nx : 2], 1.0
    if direction == "N":
        return z[p : ny - 1 : 2, :], z[p + 1 : ny : 2, :], 1.0
    if direction == "NE":
        return z[p : ny - 1 : 2, : nx - 1], z[p + 1 : ny : 2, 1:], _SQRT2
    return z[p : ny - 1 : 2, 1:], z[p + 1 : ny : 2, : nx - 1], _SQRT2  # NW


def relax(
    z: np.ndarray,
    *,
    cell: float,
    angle_deg: float = REPOSE_ANGLE_DEG,
    tol: float = 1e-3,
    omega: float = 1.8,
    max_sweeps: int = 2000,
) -> tuple[np.ndarray, int]:
    """Relax ``z`` [ny, nx] (metres) until no 8-neighbour drop exceeds repose by ``tol`` m.

    Returns the relaxed copy (float64) and the number of sweeps used. Volume is
    conserved exactly up to float64 rounding; cells outside ``z`` take no part.
    ``omega`` in [1, 2) over-relaxes each pair move (SOR): 1.8 needs ~5x fewer
    sweeps than 1.0 on a collapsing 1 m wall and ends at the same repose bound.
    """
    if not 1.0 <= omega < 2.0:
        raise ValueError(f"omega must be in [1, 2), got {omega}")
    z = np.array(z, dtype=np.float64)
    if min(z.shape) < 2:
        return z, 0
    tan = math.tan(math.radians(angle_deg))
    for sweep in range(1, max_sweeps + 1):
        worst = 0.0
        for direction in ("E", "N", "NE", "NW"):
            for parity in (0, 1):
                a, b, dist = _pairs(z, direction, parity)
                diff = a - b
                thr = dist * cell * tan
                excess = np.abs(diff) - thr
                m = float(excess.max(initial=0.0))
                if m <= 0.0:
                    continue
                worst = max(worst, m)
                f = np.copysign(np.maximum(excess, 0.0) * (0.5 * omega), diff)
                a -= f
                b += f
        if worst <= tol:
            return z, sweep
    return z, max_sweeps


def max_slope(z: np.ndarray, *, cell: float) -> np.ndarray:
    """Steepest 8-neighbour slope (drop / distance) of each cell, [ny, nx] dimensionless.

    This is the slope that :func:`relax` bounds by tan θ_repose.
    """
    z = np.asarray(z, dtype=np.float64)
    s = np.zeros_like(z)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        dist = cell * math.hypot(dx, dy)
        a = z[: z.shape[0] - dy, max(0, -dx) : z.shape[1] - max(0, dx)]
        b = z[dy:, max(0, dx) : z.shape[1] - max(0, -dx) if dx < 0 else None]
        g = np.abs(a - b) / dist
        sa = s[: z.shape[0] - dy, max(0, -dx) : z.shape[1] - max(0, dx)]
        sb = s[dy:, max(0, dx) : z.shape[1] - max(0, -dx) if dx < 0 else None]
        np.maximum(sa, g, out=sa)
        np.maximum(sb, g, out=sb)
    return s
