"""Relaxation of a heightfield to the angle of repose (cellular-automaton family).

Where the drop from a cell to one of its 8 neighbours exceeds ``dist · tan θ``,
half the excess moves downhill, so that pair then stands exactly at repose. The
pairs of one direction are updated in two interleaved sets (red/black by row or
column parity) in which no cell appears twice, so every update is a paired
−f / +f move and the total volume is conserved to rounding. Sweeping the sets in
turn is Gauss–Seidel-like and converges in tens of sweeps, where the usual
"every cell sends 1/8 of its excess at once" scheme needs hundreds.

:func:`settle` adds the hysteresis of granular slopes: soil that is moving
(cells a loading changed, and every cell an avalanche reaches) comes to rest
at the lower dynamic angle, while soil at rest holds up to the static angle of
repose, so a disturbance settles locally instead of flattening everything
within reach that stands between the two angles.
"""

from __future__ import annotations

import math

import numpy as np
from wlplan.models.machine import REPOSE_ANGLE_DEG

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
    Uses the compiled kernel when Numba is importable, else the NumPy one; both
    visit the same pairs in the same order.
    """
    if not 1.0 <= omega < 2.0:
        raise ValueError(f"omega must be in [1, 2), got {omega}")
    if _relax_compiled is None:
        return relax_numpy(z, cell=cell, angle_deg=angle_deg, tol=tol, omega=omega,
                           max_sweeps=max_sweeps)
    z = np.array(z, dtype=np.float64)
    if min(z.shape) < 2:
        return z, 0
    tan = math.tan(math.radians(angle_deg))
    mobile = np.ones(z.shape, dtype=np.uint8)
    return z, int(_relax_compiled(z, mobile, cell, tan, tan, tol, omega, max_sweeps, False))


def settle(
    z: np.ndarray,
    mobile: np.ndarray,
    *,
    cell: float,
    static_deg: float = REPOSE_ANGLE_DEG,
    dynamic_deg: float,
    tol: float = 1e-3,
    omega: float = 1.8,
    max_sweeps: int = 2000,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Relax ``z`` [ny, nx] m with hysteresis; returns (z, mobile, sweeps).

    A neighbour pair with a moving cell (``mobile`` [ny, nx] bool, True where the
    soil was disturbed) may stand at most at ``dynamic_deg``; a pair of cells at
    rest at ``static_deg``. Cells that exchange soil become moving. Conserves
    volume as :func:`relax` does; both paths visit the same pairs in the same order.
    """
    if not 1.0 <= omega < 2.0:
        raise ValueError(f"omega must be in [1, 2), got {omega}")
    z = np.array(z, dtype=np.float64)
    m = np.array(mobile, dtype=np.uint8)
    if z.shape != m.shape:
        raise ValueError(f"mobile {m.shape} must match z {z.shape}")
    if min(z.shape) < 2:
        return z, m.astype(bool), 0
    t_dyn = math.tan(math.radians(dynamic_deg))
    t_stat = math.tan(math.radians(static_deg))
    if _relax_compiled is None:
        n = _relax_numpy_kernel(z, m, cell, t_stat, t_dyn, tol, omega, max_sweeps)
    else:
        n = int(_relax_compiled(z, m, cell, t_stat, t_dyn, tol, omega, max_sweeps, True))
    return z, m.astype(bool), n


def relax_numpy(
    z: np.ndarray,
    *,
    cell: float,
    angle_deg: float = REPOSE_ANGLE_DEG,
    tol: float = 1e-3,
    omega: float = 1.8,
    max_sweeps: int = 2000,
) -> tuple[np.ndarray, int]:
    """The plain NumPy path of :func:`relax` (same arguments and result)."""
    z = np.array(z, dtype=np.float64)
    if min(z.shape) < 2:
        return z, 0
    tan = math.tan(math.radians(angle_deg))
    mobile = np.ones(z.shape, dtype=np.uint8)
    return z, _relax_numpy_kernel(z, mobile, cell, tan, tan, tol, omega, max_sweeps)


def _relax_numpy_kernel(z, mobile, cell, t_stat, t_dyn, tol, omega, max_sweeps) -> int:
    """Relax z in place (mobile updated in place); returns the sweeps used."""
    ny, nx = z.shape
    box = (0, ny, 0, nx)  # rows/cols still active; shrinks to the collapsing front
    for sweep in range(1, max_sweeps + 1):
        y0, y1, x0, x1 = box
        view = z[y0:y1, x0:x1]
        mview = mobile[y0:y1, x0:x1]
        before = view.copy()
        worst = 0.0
        for direction in ("E", "N", "NE", "NW"):
            for parity in (0, 1):
                a, b, dist = _pairs(view, direction, parity)
                ma, mb, _ = _pairs(mview, direction, parity)
                diff = a - b
                thr = np.where((ma | mb) != 0, t_dyn, t_stat) * (dist * cell)
                excess = np.abs(diff) - thr
                m = float(excess.max(initial=0.0))
                if m <= 0.0:
                    continue
                worst = max(worst, m)
                f = np.copysign(np.maximum(excess, 0.0) * (0.5 * omega), diff)
                a -= f
                b += f
                moved = (excess > 0.0).astype(np.uint8)
                ma |= moved
                mb |= moved
        if worst <= tol:
            return sweep
        rows = np.flatnonzero((view != before).any(axis=1))
        cols = np.flatnonzero((view != before).any(axis=0))
        # Only pairs touching a changed cell can gain excess, and within one sweep a
        # change travels at most one cell per sub-pass (8), hence the margin of 10.
        # Even starts keep the red/black pairing of the full grid, so the result
        # equals the compiled kernel's.
        box = (
            max(y0 + int(rows[0]) - 10, 0) & ~1,
            min(y0 + int(rows[-1]) + 11, ny),
            max(x0 + int(cols[0]) - 10, 0) & ~1,
            min(x0 + int(cols[-1]) + 11, nx),
        )
    return max_sweeps


def max_slope(z: np.ndarray, *, cell: float) -> np.ndarray:
    """Steepest 8-neighbour slope (drop / distance) of each cell, [ny, nx] dimensionless.

    This is the slope that :func:`relax` bounds by tan θ_repose.
    """
    z = np.asarray(z, dtype=np.float64)
    ny, nx = z.shape
    s = np.zeros_like(z)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        dist = cell * math.hypot(dx, dy)
        ia = (slice(0, ny - dy), slice(max(0, -dx), nx - max(0, dx)))
        ib = (slice(dy, ny), slice(max(0, dx), nx - max(0, -dx)))
        g = np.abs(z[ia] - z[ib]) / dist
        np.maximum(s[ia], g, out=s[ia])
        np.maximum(s[ib], g, out=s[ib])
    return s


def _compile():
    """The Numba kernel of :func:`relax`, or None where Numba is not installed."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(cache=True)
    def kernel(z, mobile, cell, t_stat, t_dyn, tol, omega, max_sweeps, track):  # pragma: no cover
        # track False (relax, one angle): which cells move changes no threshold, so
        # ``mobile`` is neither read nor written (a third of a pair visit's memory traffic)
        ny, nx = z.shape
        half = 0.5 * omega
        # Active box [y0, y1) × [x0, x1), shrunk to the collapsing front after each
        # sweep exactly as relax_numpy does (same pairs, same order, same result).
        y0, y1, x0, x1 = 0, ny, 0, nx
        for sweep in range(1, max_sweeps + 1):
            worst = 0.0
            r0, r1, c0, c1 = ny, -1, nx, -1  # bounding box of this sweep's changes
            for d in range(4):  # E, N, NE, NW as in _pairs
                di = 0 if d == 0 else 1
                dj = 1 if d == 0 else (0 if d == 1 else (1 if d == 2 else -1))
                scale = cell * (1.0 if d < 2 else math.sqrt(2.0))
                for p in range(2):
                    if d == 0:
                        i0, i1, istep, j0, j1, jstep = y0, y1, 1, x0 + p, x1 - 1, 2
                    else:
                        i0, i1, istep = y0 + p, y1 - 1, 2
                        j0 = x0 + 1 if dj < 0 else x0
                        j1 = x1 - 1 if dj > 0 else x1
                        jstep = 1
                    for i in range(i0, i1, istep):
                        for j in range(j0, j1, jstep):
                            diff = z[i, j] - z[i + di, j + dj]
                            moving = track and (mobile[i, j] != 0 or mobile[i + di, j + dj] != 0)
                            e = abs(diff) - (t_dyn if moving else t_stat) * scale
                            if e > 0.0:
                                worst = max(worst, e)
                                f = math.copysign(e * half, diff)
                                z[i, j] -= f
                                z[i + di, j + dj] += f
                                if track:
                                    mobile[i, j] = 1
                                    mobile[i + di, j + dj] = 1
                                r0 = min(r0, i)
                                r1 = max(r1, i + di)
                                c0 = min(c0, min(j, j + dj))
                                c1 = max(c1, max(j, j + dj))
            if worst <= tol:
                return sweep
            if r1 < 0:  # nothing moved (cannot happen with worst > tol; kept for safety)
                continue
            y0, y1 = max(r0 - 10, 0) & ~1, min(r1 + 11, ny)
            x0, x1 = max(c0 - 10, 0) & ~1, min(c1 + 11, nx)
        return max_sweeps

    return kernel


_relax_compiled = _compile()
