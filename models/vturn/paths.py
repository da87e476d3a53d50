"""V-turn paths: two cubic B-spline legs through an optimised switch-back pose (paper §4.2).

Each leg is one spline piece whose six control points solve the paper's 6x6 system
(position, first derivative ``α·d`` and a zero second derivative at both ends), in the
direction of travel (see the package's table of ``d``). The switch-back pose minimises
Eq. (curve energy and distance) inside a box behind the start pose, once per sector of
switch-back headings (a *branch*), with the compiled Powell of
:mod:`models.vturn.optimiser`; the V-turn is the branch with the lowest objective.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np
from wlplan.models.errors import InputError
from wlplan.models.scenario import RECEIVER_POSE
from wlplan.models.vturn.optimiser import sector_minima
from wlplan.models.vturn.params import DEFAULT_PARAMS, VTurnParams

# Knot vector of each spline piece: clamped cubic with 6 control points and
# uniform interior knots, s ∈ [0, 1] (Piegl & Tiller 1996; Maekawa et al. 2010).
_DEGREE = 3
_KNOTS = np.array([0.0, 0.0, 0.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0, 1.0, 1.0, 1.0])


@dataclass(frozen=True)
class VTurnPath:
    """One V-turn: a reverse leg to the switch-back pose and a forward leg from it."""

    start: np.ndarray  # [3] (x m, y m, θ rad), pose where the reverse leg begins
    end: np.ndarray  # [3] pose where the forward leg ends
    switch: np.ndarray  # [3] switch-back pose (machine heading, not travel direction)
    ctrl: np.ndarray  # [2, 6, 2] m, control points of the reverse and forward pieces
    lengths: np.ndarray  # [2] m, arc length of the reverse and forward legs
    box: np.ndarray  # [4, 2] m, corners of the switch-back box (closed polygon order)
    objective: float  # Eq. (curve energy and distance) at the switch-back (+ cone penalty)
    sector: int = 0  # switch-back heading sector (branch) this path is the optimum of

    def points(self, n: int = 200) -> np.ndarray:
        """[2, n, 2] m: points along the reverse and forward pieces, s = 0..1."""
        return np.stack([_curve(c, np.linspace(0.0, 1.0, n), 0) for c in self.ctrl])



# --- splines ---------------------------------------------------------------------------


@cache
def _system_inverse() -> np.ndarray:
    """[6, 6] inverse of the paper's 6x6 matrix of basis derivatives at s = 0 and 1."""
    a = np.zeros((6, 6))
    for row, (s, der) in enumerate([(0.0, 0), (0.0, 1), (0.0, 2), (1.0, 2), (1.0, 1), (1.0, 0)]):
        a[row] = _basis(np.array([s]), der)[0]
    return np.linalg.inv(a)


def _basis(s: np.ndarray, der: int) -> np.ndarray:
    """[K, 6]: der-th derivative of the six basis functions N_i at parameters s [K]."""
    # here, not at the top: a table look-up (every search, every worker) never builds a
    # spline, and scipy.interpolate's import is 0.4-0.6 s of each process's start
    from scipy.interpolate import BSpline

    eye = np.eye(6)
    out = np.empty((len(s), 6))
    for i in range(6):
        spl = BSpline(_KNOTS, eye[i], _DEGREE, extrapolate=False)
        out[:, i] = spl.derivative(der)(s) if der else spl(s)
    return np.nan_to_num(out)


@lru_cache(maxsize=8)
def _midpoint_basis(n: int) -> tuple[np.ndarray, ...]:
    """Bases B0..B3 [n, 6] at the n midpoints of s ∈ [0, 1] (the Δs_i of the objective)."""
    s = (np.arange(n) + 0.5) / n
    return tuple(_basis(s, der) for der in range(4))


def _curve(ctrl: np.ndarray, s: np.ndarray, der: int) -> np.ndarray:
    """[K, 2]: der-th derivative of the piece with control points ctrl [6, 2] at s [K]."""
    return _basis(np.asarray(s, dtype=float), der) @ ctrl


def _heading(theta) -> np.ndarray:
    """[..., 2] unit machine-heading vectors for angles θ [...] rad."""
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def spline_control_points(q0, d0, q1, d1, alpha: float, beta: float) -> np.ndarray:
    """[6, 2] m: control points of one piece, from the paper's 6x6 system (§4.2).

    Positions q0, q1 [2] m and unit travel directions d0, d1 [2] at s = 0 and 1;
    the first derivatives are α·d0 and β·d1 (m per unit s), the second
    derivatives are zero at both ends.
    """
    rhs = np.zeros((6, 2))
    rhs[0], rhs[1], rhs[5] = q0, alpha * np.asarray(d0, dtype=float), q1
    rhs[4] = beta * np.asarray(d1, dtype=float)
    return _system_inverse() @ rhs


def _leg_controls(start, switch, end, mags) -> np.ndarray:
    """[2, 6, 2]: control points of reverse (start → sw) and forward (sw → end) pieces.

    mags = (|C'| at start, at the switch-back, at end); see the module table for d.
    """
    h_start, h_sw, h_end = _heading(start[2]), _heading(switch[2]), _heading(end[2])
    rev = spline_control_points(start[:2], -h_start, switch[:2], -h_sw, mags[0], mags[1])
    fwd = spline_control_points(switch[:2], h_sw, end[:2], h_end, mags[1], mags[2])
    return np.stack([rev, fwd])


def _arc_lengths(ctrl: np.ndarray, n: int) -> np.ndarray:
    """[2] m: arc length of each piece by the midpoint rule with n samples."""
    b1 = _midpoint_basis(n)[1]
    return np.sqrt(((b1 @ ctrl) ** 2).sum(-1)).sum(-1) / n


@dataclass(frozen=True)
class _Energy:
    """Eq. (curve energy and distance) as a batched function of the switch-back pose.

    The control points are linear in the switch-back position q and heading
    vector h (the 6x6 system is fixed), so every curve derivative at the
    midpoint samples is ``fixed + c_q·q + c_h·h``: the optimiser's inner loop
    is a few array operations instead of two linear solves.
    """

    fixed: np.ndarray  # [3, 2n, 2] 1st..3rd derivatives from the fixed endpoints (both pieces)
    c_q: np.ndarray  # [3, 2n, 1] coefficient of the switch-back position
    c_h: np.ndarray  # [3, 2n, 1] coefficient of the switch-back heading vector
    gamma: tuple[float, float, float]
    n: int

    @classmethod
    def build(cls, start, end, mags, p: VTurnParams) -> _Energy:
        bases = _midpoint_basis(p.n_objective)[1:]
        m = [b @ _system_inverse() for b in bases]  # [n, 6]: derivative per rhs row
        h_start, h_end = _heading(start[2]), _heading(end[2])
        fixed, c_q, c_h = [], [], []
        for mk in m:
            rev = np.outer(mk[:, 0], start[:2]) + np.outer(mk[:, 1], -mags[0] * h_start)
            fwd = np.outer(mk[:, 4], mags[2] * h_end) + np.outer(mk[:, 5], end[:2])
            fixed.append(np.concatenate([rev, fwd]))
            # reverse piece ends at q with derivative -β·h; forward starts at q with α·h
            c_q.append(np.concatenate([mk[:, 5], mk[:, 0]])[:, None])
            c_h.append(np.concatenate([-mags[1] * mk[:, 4], mags[1] * mk[:, 1]])[:, None])
        return cls(np.stack(fixed), np.stack(c_q), np.stack(c_h), p.gamma, p.n_objective)

    def __call__(self, q: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """[K] objective for switch-back positions q [K, 2] m and headings phi [K] rad."""
        h = _heading(phi)
        d = self.fixed + self.c_q * q[:, None, None, :] + self.c_h * h[:, None, None, :]
        d1, d2, d3 = d[:, 0], d[:, 1], d[:, 2]  # [K, 2n, 2], per unit s
        speed2 = np.maximum((d1**2).sum(-1), 1e-12)
        speed = np.sqrt(speed2)
        cross12 = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        cross13 = d1[..., 0] * d3[..., 1] - d1[..., 1] * d3[..., 0]
        kappa = cross12 / (speed2 * speed)
        # dκ/du by the quotient rule; dκ/ds = (dκ/du) / |C'|
        dkappa = (cross13 * speed2 - 3.0 * cross12 * (d1 * d2).sum(-1)) / (speed2**3)
        g = self.gamma
        return ((g[0] * kappa**2 + g[1] * dkappa**2 + g[2]) * speed).sum(-1) / self.n



# --- switch-back optimisation -------------------------------------------------------------


def _box_frame(start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Origin [2], reverse axis [2] and lateral axis [2] of the start pose's box frame."""
    e_rev = -_heading(start[2])
    e_lat = np.array([-e_rev[1], e_rev[0]])
    return start[:2], e_rev, e_lat


def switchback_box(start, p: VTurnParams = DEFAULT_PARAMS) -> np.ndarray:
    """[4, 2] m: corners of the square box the switch-back must lie in.

    The box has side l2 and lies on the start pose's reversing ray, its near
    edge l1 behind the start point, centred laterally (our reading of
    "a box with side length l2 positioned at l1 from the endpoints", §4.2).
    """
    o, e_rev, e_lat = _box_frame(np.asarray(start, dtype=float))
    a = (p.box_offset, p.box_offset + p.box_side)
    b = (-p.box_side / 2, p.box_side / 2)
    corners = [(a[0], b[0]), (a[1], b[0]), (a[1], b[1]), (a[0], b[1])]
    return np.array([o + ai * e_rev + bi * e_lat for ai, bi in corners])


_PENALTY = 1e4  # weight of the heading-cone penalty (the objective is O(10..100))


def _search_arrays(start, end, mags, p: VTurnParams) -> tuple[np.ndarray, np.ndarray, float]:
    """(coef [2n, 5, 6], prm [18], base rad): the inputs of the compiled objective
    (models.vturn.optimiser._objective)."""
    e = _Energy.build(start, end, mags, p)
    o, e_rev, e_lat = _box_frame(start)

    def rows(x):  # [3, 2n, 2] -> [2n, 6]: d1x d1y d2x d2y d3x d3y per sample
        return x.transpose(1, 0, 2).reshape(-1, 6)

    ex, ey = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    coef = np.stack([rows(e.fixed + e.c_q * o), rows(e.c_q * e_rev), rows(e.c_q * e_lat),
                     rows(e.c_h * ex), rows(e.c_h * ey)], axis=1)
    half = p.box_side / 2
    prm = np.array([*o, *e_rev, *e_lat, *start[:2], *end[:2], p.box_offset + half, half,
                    0.0, 0.0, *p.gamma, _PENALTY])
    return np.ascontiguousarray(coef), prm, math.atan2(e_rev[1], e_rev[0])


def _optimise_sectors(start, end, mags, p: VTurnParams) -> np.ndarray:
    """[sectors, 4]: (objective, x m, y m, heading rad) of the best switch-back per sector.

    The objective has several local minima: V shapes that reverse far and drive
    forward a short way, or the other way round, or wind the heading either way.
    They tie at some dig poses, and the time jumps where the winner changes, so
    each sector of switch-back headings (in the box frame) is searched on its
    own: the table interpolates each branch separately (models.vturn_table).
    The box and the sector are mapped onto the whole plane by sines (see
    _objective), and Powell runs from the best point of a fixed scan. Same
    endpoints, same bits.
    """
    coef, prm, base = _search_arrays(start, end, mags, p)
    out = sector_minima(coef, prm, base, p.sectors, p.scan[0], p.scan[1], p.xtol, p.ftol,
                         p.maxfev)
    o, e_rev, e_lat = _box_frame(start)
    xy = o + out[:, 1:2] * e_rev + out[:, 2:3] * e_lat
    heading = np.remainder(out[:, 3] + math.pi, 2 * math.pi) - math.pi
    return np.column_stack([out[:, 0], xy, heading])


def vturn_branches(start, end, *, mags, p: VTurnParams = DEFAULT_PARAMS) -> list[VTurnPath]:
    """The optimal V-turn in each switch-back heading sector, from pose start to pose end.

    mags = (|C'| at start, at the switch-back, at end), m per unit s. A sector
    whose heading cone is empty comes back with a penalty-sized objective.
    """
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    box = switchback_box(start, p)
    paths = []
    for k, (obj, *switch) in enumerate(_optimise_sectors(start, end, mags, p)):
        switch = np.array(switch)
        ctrl = _leg_controls(start, switch, end, mags)
        paths.append(VTurnPath(start=start, end=end, switch=switch, ctrl=ctrl,
                               lengths=_arc_lengths(ctrl, p.n_length), box=box,
                               objective=float(obj), sector=k))
    return paths


def best_branch(branches: list[VTurnPath]) -> VTurnPath:
    """The branch with the lowest objective; the first (lowest sector) on a tie."""
    return min(branches, key=lambda path: path.objective)


def dump_machine_pose(receiver_pose, p: VTurnParams = DEFAULT_PARAMS) -> np.ndarray:
    """[3] machine pose at the dump from the receiver pose (x m, y m, θ rad).

    θ of the receiver is read as its outward normal, the direction the
    loader backs away in; the machine faces the receiver, heading
    θ + dump_heading_offset (π by default; see docs/vturn.md).
    """
    pose = _check_pose(receiver_pose, "dump pose").copy()
    pose[2] = math.remainder(pose[2] + p.dump_heading_offset, 2 * math.pi)
    return pose


def vturn_paths(dig_pose, dump_pose=RECEIVER_POSE, *, p: VTurnParams = DEFAULT_PARAMS):
    """(V-turn-1, V-turn-2) paths: dump → V1 → dig and dig → V2 → dump."""
    b1, b2 = vturn_paths_branches(dig_pose, dump_pose, p=p)
    return best_branch(b1), best_branch(b2)


def vturn_paths_branches(dig_pose, dump_pose=RECEIVER_POSE, *,
                         p: VTurnParams = DEFAULT_PARAMS) -> tuple[list, list]:
    """Every branch (vturn_branches) of V-turn-1 and of V-turn-2 for one dig pose."""
    dig, dump = _check_pose(dig_pose, "dig pose"), dump_machine_pose(dump_pose, p)
    if math.hypot(dig[0] - dump[0], dig[1] - dump[1]) < 1e-3:
        raise InputError("dig and dump points coincide")
    b1 = vturn_branches(dump, dig, mags=(p.mag_dump, p.mag_v1, p.mag_dig), p=p)
    b2 = vturn_branches(dig, dump, mags=(p.mag_dig, p.mag_v2, p.mag_dump), p=p)
    return b1, b2



def _check_pose(pose, what: str) -> np.ndarray:
    arr = np.asarray(pose, dtype=float)
    if arr.shape != (3,):
        raise InputError(f"{what} must be (x, y, theta), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{what} must be finite, got {arr.tolist()}")
    return arr

