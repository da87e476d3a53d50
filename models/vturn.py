"""The V-turn transport model (paper §4.2, SPEC §3): paths, dynamics, time and work.

A loading cycle drives twice between the receiver (dump) and the pile (dig):

- **V-turn-1**: reverse out from the dump to the switch-back point ``x_V1``,
  then drive forward to the dig point.
- **V-turn-2**: reverse out of the pile from the dig point to ``x_V2``, then
  drive forward to the dump.

Both have the same shape, a *reverse leg* from the start pose to a switch-back
pose and a *forward leg* from there to the end pose, so one function builds
both. Each leg is a cubic B-spline piece whose six control points solve the
Maekawa-style 6x6 system of the paper (position, first derivative ``α·d`` and a
zero second derivative at both ends). Spline pieces are parametrised in the
direction of *travel*, so the travel directions ``d`` are:

=====================  ==========================  ==========================
leg                    d0 (at its start)           d1 (at its end)
=====================  ==========================  ==========================
reverse, start → sw    ``-h(start)``               ``-h(sw)``
forward, sw → end      ``+h(sw)``                  ``+h(end)``
=====================  ==========================  ==========================

where ``h(θ) = (cos θ, sin θ)`` is the machine heading. The machine heading at
the switch-back is shared by both legs (the direction condition of the paper);
the path itself has a cusp there because the machine changes gear. The
switch-back pose minimises Eq. (curve energy and distance) with Powell's
method, inside a square box placed behind the start pose: once per sector of
switch-back headings (the *branches*: different V shapes), and the branch with
the lowest objective is the V-turn.

Time and work come from integrating ``M_tot dv/dt = f − μ_r M_tot g``
(paper Eq. acc_model, with ``C_r = μ_r M_tot g``) along each leg from rest to
rest; the work is what the engine spends on that traction through the torque
converter and gearbox (:mod:`models.driveline`). Everything here is a pure
function of arrays and floats; the look-up table over dig poses lives in
:mod:`models.vturn_table`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import cache, lru_cache
from typing import NamedTuple

import numpy as np
from scipy.interpolate import BSpline
from wlplan.models import driveline, machine
from wlplan.models.driveline import engine_power, max_force
from wlplan.models.errors import InputError
from wlplan.models.jit import jit
from wlplan.models.scenario import RECEIVER_POSE

# Bumped whenever the model's maths changes in a way no parameter captures, so
# a table built by older code is recognised as stale (see models.vturn_table).
MODEL_VERSION = "vturn-3"  # 3: work drawn from the engine through the driveline

# Constant deceleration of the braking phase into every stop (paper: "a constant
# brake force"; it gives no value). 1.5 m/s² ≈ 0.15 g is a firm but routine
# operator stop on gravel: well inside the service-brake capability that
# ISO 3450 demands of earth-moving machines, and about what a loader needs to
# stop from 8 km/h in the ~1.6 m it usually has when it reaches the pile.
BRAKE_DECEL = 1.5  # m/s², assumption (see docs/vturn.md)

# Knot vector of each spline piece: clamped cubic with 6 control points and
# uniform interior knots, s ∈ [0, 1] (Piegl & Tiller 1996; Maekawa et al. 2010).
_DEGREE = 3
_KNOTS = np.array([0.0, 0.0, 0.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0, 1.0, 1.0, 1.0])


@dataclass(frozen=True)
class VTurnParams:
    """Every setting of the V-turn model; the look-up table hashes all of them.

    Defaults are the paper's (§4.2) unless a comment says otherwise.
    """

    # --- paths (paper §4.2) ---
    mag_dump: float = 10.0  # m per unit s, |dC/ds| at the dump point
    mag_dig: float = 30.0  # m per unit s, |dC/ds| at the dig point
    mag_v1: float = 5.0  # m per unit s, |dC/ds| at the switch-back of V-turn-1
    mag_v2: float = 5.0  # m per unit s, |dC/ds| at the switch-back of V-turn-2
    gamma: tuple[float, float, float] = (10.0, 10.0, 1.0)  # weights on Σκ²Δs, Σκ'²Δs, ΣΔs
    box_offset: float = 5.0  # m, l1: gap from the start pose to the near edge of the box
    box_side: float = 10.0  # m, l2: side of the square switch-back box
    n_objective: int = 64  # midpoint samples per piece for the objective sums
    n_length: int = 512  # midpoint samples per piece for the final arc length
    # --- optimiser (SciPy Powell) ---
    xtol: float = 1e-4  # Powell tolerance on the search coordinates (sin-mapped, ~rad)
    ftol: float = 1e-9  # Powell relative tolerance on the objective
    maxfev: int = 4000  # evaluations per Powell run (checked once per iteration)
    sectors: int = 12  # switch-back heading sectors (branches), 30° each
    scan: tuple[int, int] = (5, 5)  # start scan per sector: points along box a, box b
    dump_heading_offset: float = math.pi  # rad, machine heading at dump = receiver θ + this
    # --- dynamics ---
    dt: float = 0.01  # s, integration step (paper: 10 ms)
    v_cruise: float = 8.0 / 3.6  # m/s, target speed forward and reverse (paper: 8.0 km/h)
    v_approach: float = 11.4 / 3.6  # m/s, target in the last approach_len before the dig point
    approach_len: float = 5.0  # m
    throttle_rate: float = machine.THROTTLE_RATE  # 1/s, max throttle increase rate
    throttle_tau: float = 0.5  # s, speed-controller time constant (assumption)
    mass_vehicle: float = machine.MASS_VEHICLE  # kg
    engine_power: float = machine.ENGINE_POWER  # W, rated engine power
    v_couple: float = driveline.V_COUPLE_TRAVEL  # m/s, converter speed ratio 1 (2nd gear)
    stall_ratio: float = driveline.STALL_RATIO  # -, converter stall torque ratio
    coupling: float = driveline.COUPLING  # -, converter coupling point
    gear_eff: float = driveline.GEAR_EFF  # -, gearbox, axles and final drives
    traction_max: float = machine.TRACTION_MAX  # N, adhesion-limited tractive effort
    rolling_coeff: float = machine.ROLLING_COEFF  # -, μ_r
    g: float = machine.G  # m/s²
    brake_decel: float = BRAKE_DECEL  # m/s²
    model_version: str = MODEL_VERSION

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if isinstance(value, str):
                continue
            values = value if isinstance(value, tuple) else (value,)
            if not all(math.isfinite(v) for v in values):
                raise InputError(f"V-turn parameter {name} must be finite, got {value}")
        positive = (
            "mag_dump mag_dig mag_v1 mag_v2 box_offset box_side dt v_cruise v_approach "
            "throttle_rate throttle_tau mass_vehicle engine_power v_couple stall_ratio coupling "
            "gear_eff traction_max g brake_decel "
            "xtol ftol n_objective n_length maxfev sectors"
        ).split()
        bad = [n for n in positive if not getattr(self, n) > 0]
        if bad:
            raise InputError(f"V-turn parameters must be positive: {', '.join(bad)}")
        if self.rolling_coeff < 0 or self.approach_len < 0 or min(self.gamma) < 0:
            raise InputError("rolling_coeff, approach_len and gamma must be >= 0")
        if len(self.scan) != 2 or min(self.scan) < 1:
            raise InputError(f"scan needs two counts >= 1, got {self.scan}")

    def as_dict(self) -> dict:
        """All fields as JSON-ready values (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


DEFAULT_PARAMS = VTurnParams()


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


class VTurnCost(NamedTuple):
    """Direct-model result for one dig pose: seconds and joules, and the paths."""

    t1: float  # s, V-turn-1 duration
    w1: float  # J, V-turn-1 engine work for traction (through the driveline)
    t2: float  # s, V-turn-2 duration
    w2: float  # J, V-turn-2 engine work for traction (through the driveline)
    details: VTurnDetails


@dataclass(frozen=True)
class VTurnDetails:
    v1: VTurnPath  # dump → V1 → dig
    v2: VTurnPath  # dig → V2 → dump
    mass: float  # kg, load carried on V-turn-2
    params: VTurnParams = field(repr=False)


@dataclass(frozen=True)
class LegProfile:
    """Speed and traction force along one leg, from rest to rest."""

    t: np.ndarray  # [K] s since the leg started
    s: np.ndarray  # [K] m travelled along the leg
    v: np.ndarray  # [K] m/s, speed (>= 0; direction is the leg's gear)
    f: np.ndarray  # [K] N, traction force (negative while braking)
    time: float  # s, leg duration
    work: float  # J, ∫ P_in(f, v) dt, the engine work the tractive force draws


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
    """(coef [2n, 5, 6], prm [18], base rad): the compiled objective's inputs (_objective)."""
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
    out = _sector_minima(coef, prm, base, p.sectors, p.scan[0], p.scan[1], p.xtol, p.ftol,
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


# --- dynamics --------------------------------------------------------------------------------


def _leg_loop(length: float, mass: float, approach: bool, p: VTurnParams, record: bool):
    """Integrate M dv/dt = f − μ_r M g over one leg from rest to rest (Eq. acc_model).

    The throttle u ∈ [0, 1] scales the available traction
    f_max(v) = min(traction limit, what the engine drives through the converter
    at v, models.driveline.max_force); a proportional speed
    controller asks for the throttle that reaches the target speed in
    throttle_tau, and u may rise by at most throttle_rate per second. When
    the remaining distance equals the stopping distance v²/(2 a_b), the leg
    ends with one constant deceleration that lands exactly at rest on the
    stop, so the time has no 10 ms quantisation. The work is the engine work
    the traction draws through the converter and gearbox (models.driveline),
    not the work at the wheels: the converter's slip is most of a V-turn's cost.
    Returns (time s, work J, samples [K, 4] of t, s, v, f or None).
    """
    m_tot = p.mass_vehicle + mass
    c_r = p.rolling_coeff * m_tot * p.g
    args = (length, m_tot, c_r, approach, p.v_cruise, p.v_approach, p.approach_len,
            p.traction_max, p.engine_power, p.v_couple, p.stall_ratio, p.coupling, p.gear_eff,
            p.throttle_tau, p.throttle_rate, p.dt, p.brake_decel)
    t, s, v, work, steps = _leg_kernel(*args, np.empty((0, 4)))
    rows = None
    if record:  # a second, identical run fills the samples
        samples = np.zeros((steps + 1, 4))
        _leg_kernel(*args, samples)
        rows = list(map(tuple, samples))
    return _brake(t, s, v, length - s, m_tot, c_r, work, rows, p.dt)


def _brake(t, s, v, d_rem, m_tot, c_r, work, rows, dt):
    """Close a leg with constant deceleration v²/(2 d_rem) to rest at the stop."""
    a = v * v / (2.0 * max(d_rem, 1e-9))
    t_b = v / a
    if rows is not None:
        f_b = c_r - m_tot * a  # the brake force: negative, so no positive work
        for tau in np.append(np.arange(dt, t_b, dt), t_b):
            rows.append((t + tau, s + v * tau - 0.5 * a * tau**2, max(v - a * tau, 0.0), f_b))
        rows.append((t + t_b, s + d_rem, 0.0, 0.0))
    return t + t_b, work, (np.array(rows) if rows is not None else None)


def leg_time_work(length: float, mass: float = 0.0, *, approach: bool = False,
                  p: VTurnParams = DEFAULT_PARAMS) -> tuple[float, float]:
    """(time s, work J) of one leg of length m with load mass kg, rest to rest.

    approach: the leg ends at the dig point, so its last approach_len metres
    target v_approach (paper: 11.4 km/h).
    """
    if not (math.isfinite(length) and length > 0):
        raise InputError(f"leg length must be positive and finite, got {length}")
    t, w, _ = _leg_loop(float(length), _check_mass(mass), approach, p, record=False)
    return t, w


def leg_profile(length: float, mass: float = 0.0, *, approach: bool = False,
                p: VTurnParams = DEFAULT_PARAMS) -> LegProfile:
    """Speed and force profile of one leg (for plots like the paper's Fig. 7)."""
    if not (math.isfinite(length) and length > 0):
        raise InputError(f"leg length must be positive and finite, got {length}")
    t, w, rows = _leg_loop(float(length), _check_mass(mass), approach, p, record=True)
    return LegProfile(t=rows[:, 0], s=rows[:, 1], v=rows[:, 2], f=rows[:, 3], time=t, work=w)


def path_time_work(path: VTurnPath, mass: float, *, approach_end: bool,
                   p: VTurnParams = DEFAULT_PARAMS) -> tuple[float, float]:
    """(time s, work J) of a whole V-turn: reverse leg then forward leg, each rest to rest."""
    t_r, w_r = leg_time_work(path.lengths[0], mass, p=p)
    t_f, w_f = leg_time_work(path.lengths[1], mass, approach=approach_end, p=p)
    return t_r + t_f, w_r + w_f


# --- compiled kernels ------------------------------------------------------------------------
#
# The switch-back search runs one Powell minimisation per heading sector (12 per
# V-turn) and the table runs it at thousands of poses, so the objective, SciPy's
# Powell method and the leg dynamics are plain loops that Numba compiles. Without
# Numba the same functions run as Python: the same maths, far slower.


@jit
def _objective(coef, prm, u0, u1, u2):
    """Eq. (curve energy and distance) plus the cone penalty at search coordinates u.

    The switch-back is a = a_mid + l2/2·sin u0 along the box's reverse axis,
    b = l2/2·sin u1 across it and φ = centre + half·sin u2: every u lies in the box
    and the heading sector, so Powell needs no bounds, and an optimum on a box edge
    is a smooth stationary point instead of a kink in a penalty.
    coef [2n, 5, 6]: d1x d1y d2x d2y d3x d3y at the 2n midpoint samples are
    coef[:, 0] + a·coef[:, 1] + b·coef[:, 2] + cos φ·coef[:, 3] + sin φ·coef[:, 4].
    prm [18]: box origin, e_rev, e_lat, start xy, end xy (0..9), a_mid, l2/2,
    sector centre and half-width (10..13), γ (14..16), penalty weight (17).
    """
    a = prm[10] + prm[11] * math.sin(u0)
    b = prm[11] * math.sin(u1)
    phi = prm[12] + prm[13] * math.sin(u2)
    ca, sa = math.cos(phi), math.sin(phi)
    d = np.empty(6)
    total = 0.0
    for j in range(coef.shape[0]):
        for r in range(6):
            d[r] = (coef[j, 0, r] + a * coef[j, 1, r] + b * coef[j, 2, r]
                    + ca * coef[j, 3, r] + sa * coef[j, 4, r])
        speed2 = max(d[0] * d[0] + d[1] * d[1], 1e-12)
        speed = math.sqrt(speed2)
        cross12 = d[0] * d[3] - d[1] * d[2]
        cross13 = d[0] * d[5] - d[1] * d[4]
        kappa = cross12 / (speed2 * speed)
        # dκ/du by the quotient rule; dκ/ds = (dκ/du) / |C'|
        dkappa = (cross13 * speed2 - 3.0 * cross12 * (d[0] * d[2] + d[1] * d[3])) / (
            speed2 * speed2 * speed2)
        total += (prm[14] * kappa * kappa + prm[15] * dkappa * dkappa + prm[16]) * speed
    qx = prm[0] + a * prm[2] + b * prm[4]
    qy = prm[1] + a * prm[3] + b * prm[5]
    violation = 0.0
    # the heading cone: face back to the start and on to the end; outside it a piece
    # doubles back into a hairpin whose tip falls between the samples (docs/vturn.md)
    for t in range(2):
        tx, ty = prm[6 + 2 * t] - qx, prm[7 + 2 * t] - qy
        cos = (ca * tx + sa * ty) / max(math.sqrt(tx * tx + ty * ty), 1e-9)
        if cos < 0.0:
            violation += cos * cos
    return total / (coef.shape[0] // 2) + prm[17] * violation


@jit
def _along(coef, prm, p0, d, alpha):
    """The objective at p0 + alpha·d (the line function of Powell's line searches)."""
    return _objective(coef, prm, p0[0] + alpha * d[0], p0[1] + alpha * d[1],
                      p0[2] + alpha * d[2])


@jit
def _line_search(coef, prm, p0, d, tol):
    """(alpha, f, evaluations): SciPy's bracket + Brent line minimisation along d from p0.

    A line-for-line port of scipy.optimize's ``bracket`` (from 0, 1) and ``Brent``,
    which ``_linesearch_powell`` uses; an invalid bracket returns its best point,
    as SciPy's ``_recover_from_bracket_error`` does, and so does a bracket search
    past 1,000 steps (where SciPy raises).
    """
    gold, grow = 1.618034, 110.0
    xa, xb = 0.0, 1.0
    fa, fb = _along(coef, prm, p0, d, xa), _along(coef, prm, p0, d, xb)
    if fa < fb:
        xa, xb, fa, fb = xb, xa, fb, fa
    xc = xb + gold * (xb - xa)
    fc = _along(coef, prm, p0, d, xc)
    n = 3
    it = 0
    while fc < fb and it <= 1000:
        it += 1
        tmp1 = (xb - xa) * (fb - fc)
        tmp2 = (xb - xc) * (fb - fa)
        val = tmp2 - tmp1
        denom = 2.0e-21 if abs(val) < 1e-21 else 2.0 * val
        w = xb - ((xb - xc) * tmp2 - (xb - xa) * tmp1) / denom
        wlim = xb + grow * (xc - xb)
        if (w - xc) * (xb - w) > 0.0:
            fw = _along(coef, prm, p0, d, w)
            n += 1
            if fw < fc:
                xa, xb, fa, fb = xb, w, fb, fw
                break
            elif fw > fb:
                xc, fc = w, fw
                break
            w = xc + gold * (xc - xb)
            fw = _along(coef, prm, p0, d, w)
            n += 1
        elif (w - wlim) * (wlim - xc) >= 0.0:
            w = wlim
            fw = _along(coef, prm, p0, d, w)
            n += 1
        elif (w - wlim) * (xc - w) > 0.0:
            fw = _along(coef, prm, p0, d, w)
            n += 1
            if fw < fc:
                xb, xc = xc, w
                w = xc + gold * (xc - xb)
                fb, fc = fc, fw
                fw = _along(coef, prm, p0, d, w)
                n += 1
        else:
            w = xc + gold * (xc - xb)
            fw = _along(coef, prm, p0, d, w)
            n += 1
        xa, xb, xc, fa, fb, fc = xb, xc, w, fb, fc, fw
    valid = ((fb < fc and fb <= fa) or (fb < fa and fb <= fc)) and (
        (xa < xb < xc) or (xc < xb < xa)) and math.isfinite(xa + xb + xc)
    if not valid:
        if fa <= fb and fa <= fc:
            return xa, fa, n
        return (xb, fb, n) if fb <= fc else (xc, fc, n)
    # Brent's method on the bracket (SciPy's Brent.optimize, maxiter 500)
    x = w = v = xb
    fx = fw = fv = fb
    a, b = (xa, xc) if xa < xc else (xc, xa)
    deltax = rat = 0.0
    for _ in range(500):
        tol1 = tol * abs(x) + 1e-11
        tol2 = 2.0 * tol1
        xmid = 0.5 * (a + b)
        if abs(x - xmid) < (tol2 - 0.5 * (b - a)):
            break
        if abs(deltax) <= tol1:
            deltax = a - x if x >= xmid else b - x
            rat = 0.3819660 * deltax
        else:
            tmp1 = (x - w) * (fx - fv)
            tmp2 = (x - v) * (fx - fw)
            p = (x - v) * tmp2 - (x - w) * tmp1
            tmp2 = 2.0 * (tmp2 - tmp1)
            if tmp2 > 0.0:
                p = -p
            tmp2 = abs(tmp2)
            dx_temp = deltax
            deltax = rat
            if p > tmp2 * (a - x) and p < tmp2 * (b - x) and abs(p) < abs(0.5 * tmp2 * dx_temp):
                rat = p * 1.0 / tmp2
                u = x + rat
                if (u - a) < tol2 or (b - u) < tol2:
                    rat = tol1 if xmid - x >= 0 else -tol1
            else:
                deltax = a - x if x >= xmid else b - x
                rat = 0.3819660 * deltax
        if abs(rat) < tol1:
            u = x + tol1 if rat >= 0 else x - tol1
        else:
            u = x + rat
        fu = _along(coef, prm, p0, d, u)
        n += 1
        if fu > fx:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, w, fv, fw = w, u, fw, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
        else:
            if u >= x:
                a = x
            else:
                b = x
            v, w, x, fv, fw, fx = w, x, u, fw, fx, fu
    return x, fx, n


@jit
def _powell(coef, prm, x0, xtol, ftol, maxfev):
    """(x [3], f, evaluations): SciPy's modified Powell method (``_minimize_powell``).

    A port without bounds; maxfev is checked once per iteration instead of
    interrupting a line search.
    """
    n_dim = 3
    x = x0.copy()
    fval = _objective(coef, prm, x[0], x[1], x[2])
    nfev = 1
    direc = np.eye(n_dim)
    x1 = x.copy()
    while True:
        fx = fval
        bigind = 0
        delta = 0.0
        for i in range(n_dim):
            fx2 = fval
            alpha, fval, k = _line_search(coef, prm, x,
                                          direc[i], xtol * 100)
            x = x + alpha * direc[i]
            nfev += k
            if fx2 - fval > delta:
                delta = fx2 - fval
                bigind = i
        if 2.0 * (fx - fval) <= ftol * (abs(fx) + abs(fval)) + 1e-20 or nfev >= maxfev:
            break
        direc1 = x - x1
        x1 = x.copy()
        x2 = x + direc1
        fx2 = _objective(coef, prm, x2[0], x2[1], x2[2])
        nfev += 1
        if fx > fx2:
            t = 2.0 * (fx + fx2 - 2.0 * fval)
            temp = fx - fval - delta
            t *= temp * temp
            temp = fx - fx2
            t -= delta * temp * temp
            if t < 0.0:
                alpha, fval, k = _line_search(coef, prm, x,
                                              direc1, xtol * 100)
                nfev += k
                step = alpha * direc1
                x = x + step
                if step[0] != 0.0 or step[1] != 0.0 or step[2] != 0.0:
                    direc[bigind] = direc[n_dim - 1]
                    direc[n_dim - 1] = step
    return x, fval, nfev


@jit
def _sector_minima(coef, prm, base, sectors, scan_a, scan_b, xtol, ftol, maxfev):
    """[sectors, 5]: (objective, a m, b m, φ rad, evaluations) of each sector's switch-back.

    Sector k holds the headings centre_k ± π/sectors, centre_k = base − π + (2k+1)π/sectors
    (base: the box's reverse axis). Powell starts from the best point of a
    scan_a × scan_b scan of the box (cell centres) at the sector's centre heading;
    the first best wins. prm as in _objective; its sector entries are overwritten.
    """
    out = np.empty((sectors, 5))
    x0 = np.zeros(3)
    prm[13] = math.pi / sectors
    for k in range(sectors):
        prm[12] = base - math.pi + (2 * k + 1) * math.pi / sectors
        best = math.inf
        for i in range(scan_a):
            for j in range(scan_b):
                ua = math.asin(2.0 * (i + 0.5) / scan_a - 1.0)
                ub = math.asin(2.0 * (j + 0.5) / scan_b - 1.0)
                f = _objective(coef, prm, ua, ub, 0.0)
                if f < best:
                    best = f
                    x0[0], x0[1], x0[2] = ua, ub, 0.0
        x, f, nfev = _powell(coef, prm, x0, xtol, ftol, maxfev)
        out[k, 0] = f
        out[k, 1] = prm[10] + prm[11] * math.sin(x[0])
        out[k, 2] = prm[11] * math.sin(x[1])
        out[k, 3] = prm[12] + prm[13] * math.sin(x[2])
        out[k, 4] = nfev + scan_a * scan_b
    return out


@jit
def _leg_kernel(length, m_tot, c_r, approach, v_cruise, v_approach, approach_len, f_trac,
                power, v_c, mu0, nu_c, eta_g, tau, rate, dt, a_b, rows):
    """Integrate one leg up to the start of braking; fills rows [K, 4] when it has K > 0.

    Returns (t, s, v, work, steps). See _leg_loop for the model.
    """
    v = s = u = t = work = 0.0
    steps = 0
    while True:
        d_rem = length - s
        if v > 0.0 and v * v >= 2.0 * a_b * d_rem:
            return t, s, v, work, steps
        v_t = v_approach if approach and d_rem <= approach_len else v_cruise
        f_max = min(f_trac, max_force(v, power, v_c, mu0, nu_c, eta_g))
        u_star = min(max((m_tot * (v_t - v) / tau + c_r) / f_max, 0.0), 1.0)
        u = min(u_star, u + rate * dt)
        f = u * f_max
        v_new = max(v + (f - c_r) / m_tot * dt, 0.0)  # static friction holds a machine at rest
        v_mid = 0.5 * (v + v_new)
        s += v_mid * dt
        work += engine_power(f, v_mid, v_c, mu0, nu_c, eta_g) * dt
        v, t = v_new, t + dt
        steps += 1
        if rows.shape[0] > steps:
            rows[steps, 0], rows[steps, 1], rows[steps, 2], rows[steps, 3] = t, s, v, f


# --- the direct model ---------------------------------------------------------------------


def vturn_cost(dig_pose, *, mass: float = 0.0, dump_pose=RECEIVER_POSE,
               p: VTurnParams = DEFAULT_PARAMS) -> VTurnCost:
    """Direct V-turn model for one dig pose (x m, y m, θ rad): optimise, then integrate.

    mass is the load in kg carried on V-turn-2 (V-turn-1 runs empty).
    Costs a few tens of milliseconds (compiled); the search uses models.vturn_table.
    """
    mass = _check_mass(mass)
    v1, v2 = vturn_paths(dig_pose, dump_pose, p=p)
    t1, w1 = path_time_work(v1, 0.0, approach_end=True, p=p)
    t2, w2 = path_time_work(v2, mass, approach_end=False, p=p)
    return VTurnCost(t1, w1, t2, w2, VTurnDetails(v1=v1, v2=v2, mass=mass, params=p))


def _check_pose(pose, what: str) -> np.ndarray:
    arr = np.asarray(pose, dtype=float)
    if arr.shape != (3,):
        raise InputError(f"{what} must be (x, y, theta), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def _check_mass(mass) -> float:
    m = float(mass)
    if not math.isfinite(m) or m < 0:
        raise InputError(f"load mass must be finite and >= 0 kg, got {mass}")
    return m
