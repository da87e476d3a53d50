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
method, inside a square box placed behind the start pose.

Time and work come from integrating ``M_tot dv/dt = f − μ_r M_tot g``
(paper Eq. acc_model, with ``C_r = μ_r M_tot g``) along each leg from rest to
rest. Everything here is a pure function of arrays and floats; the look-up
table over dig poses lives in :mod:`models.vturn_table`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import cache, lru_cache
from typing import NamedTuple

import numpy as np
from scipy.interpolate import BSpline
from scipy.optimize import minimize

from models import machine
from models.errors import InputError
from models.scenario import RECEIVER_POSE

# Bumped whenever the model's maths changes in a way no parameter captures, so
# a table built by older code is recognised as stale (see models.vturn_table).
MODEL_VERSION = "vturn-1"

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
    xtol: float = 1e-4  # Powell line-search tolerance on (m, m, rad)
    ftol: float = 1e-9  # Powell relative tolerance on the objective
    maxfev: int = 4000  # evaluations per start
    scan: tuple[int, int, int] = (5, 5, 12)  # coarse scan points along box a, box b, heading
    starts: int = 2  # Powell runs, from the best scan points
    dump_heading_offset: float = math.pi  # rad, machine heading at dump = receiver θ + this
    # --- dynamics ---
    dt: float = 0.01  # s, integration step (paper: 10 ms)
    v_cruise: float = 8.0 / 3.6  # m/s, target speed forward and reverse (paper: 8.0 km/h)
    v_approach: float = 11.4 / 3.6  # m/s, target in the last approach_len before the dig point
    approach_len: float = 5.0  # m
    throttle_rate: float = machine.THROTTLE_RATE  # 1/s, max throttle increase rate
    throttle_tau: float = 0.5  # s, speed-controller time constant (assumption)
    mass_vehicle: float = machine.MASS_VEHICLE  # kg
    wheel_power: float = machine.WHEEL_POWER  # W, engine power × drive efficiency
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
            "throttle_rate throttle_tau mass_vehicle wheel_power traction_max g brake_decel "
            "xtol ftol n_objective n_length maxfev starts"
        ).split()
        bad = [n for n in positive if not getattr(self, n) > 0]
        if bad:
            raise InputError(f"V-turn parameters must be positive: {', '.join(bad)}")
        if self.rolling_coeff < 0 or self.approach_len < 0 or min(self.gamma) < 0:
            raise InputError("rolling_coeff, approach_len and gamma must be >= 0")
        if len(self.scan) != 3 or min(self.scan) < 1:
            raise InputError(f"scan needs three counts >= 1, got {self.scan}")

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
    objective: float  # value of Eq. (curve energy and distance) at the switch-back

    def points(self, n: int = 200) -> np.ndarray:
        """[2, n, 2] m: points along the reverse and forward pieces, s = 0..1."""
        return np.stack([_curve(c, np.linspace(0.0, 1.0, n), 0) for c in self.ctrl])


class VTurnCost(NamedTuple):
    """Direct-model result for one dig pose: seconds and joules, and the paths."""

    t1: float  # s, V-turn-1 duration
    w1: float  # J, V-turn-1 positive traction work
    t2: float  # s, V-turn-2 duration
    w2: float  # J, V-turn-2 positive traction work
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
    work: float  # J, ∫ max(0, f) v dt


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


def _to_world(z: np.ndarray, frame) -> tuple[np.ndarray, np.ndarray]:
    """World positions [K, 2] and headings [K] from box coordinates z [K, 3] = (a, b, φ)."""
    o, e_rev, e_lat = frame
    return o + z[:, :1] * e_rev + z[:, 1:2] * e_lat, z[:, 2]


def _optimise_switch(start, end, mags, p: VTurnParams) -> tuple[np.ndarray, float]:
    """Switch-back pose [3] and objective: a coarse scan, then Powell from its best points.

    The objective has local minima (the switch-back heading can wind either
    way), so a fixed grid over the box and all headings is evaluated in one
    batch first and Powell polishes the ``p.starts`` best grid points; the
    lowest result wins. Same endpoints, same answer.
    """
    energy, frame = _Energy.build(start, end, mags, p), _box_frame(start)
    lo = np.array([p.box_offset, -p.box_side / 2])
    hi = lo + p.box_side

    def batch(z):
        # SciPy's bounded Powell can return a point worse than its start (its
        # bounded line search skips the current point), so the box is kept by
        # clipping plus a steep penalty on the excess instead.
        inside = np.concatenate([np.clip(z[:, :2], lo, hi), z[:, 2:]], axis=1)
        q, phi = _to_world(inside, frame)
        excess = ((z[:, :2] - inside[:, :2]) ** 2).sum(-1) + _cone_violation(q, phi, start, end)
        return energy(q, phi) + _PENALTY * excess

    grid = _scan_grid(lo, hi, p.scan)
    best = None
    for z0 in grid[np.argsort(batch(grid), kind="stable")[: p.starts]]:
        res = minimize(lambda z: float(batch(z[None, :])[0]), z0, method="Powell",
                       options={"xtol": p.xtol, "ftol": p.ftol, "maxfev": p.maxfev})
        if best is None or res.fun < best.fun:
            best = res
    z = np.concatenate([np.clip(best.x[:2], lo, hi), best.x[2:]])
    xy, phi = _to_world(z[None, :], frame)
    pose = np.array([xy[0, 0], xy[0, 1], math.remainder(phi[0], 2 * math.pi)])
    return pose, float(energy(xy, phi)[0])


_PENALTY = 1e4  # weight of the box and heading-cone penalties (objective is O(10..100))


def _cone_violation(q: np.ndarray, phi: np.ndarray, start, end) -> np.ndarray:
    """[K] squared violation of "the machine at the switch-back faces into the V".

    At the apex of a V the machine heading points back toward where it
    reversed from and on toward where it drives to (within 90° of both). A
    heading outside that cone makes a spline piece double back on itself: a
    hairpin whose sharp tip falls between the objective's samples and so
    looks cheap, yet no operator drives it.
    """
    h = _heading(phi)
    out = np.zeros(len(q))
    for target in (start, end):
        to = target[:2] - q
        cos = (h * to).sum(-1) / np.maximum(np.linalg.norm(to, axis=-1), 1e-9)
        out += np.minimum(cos, 0.0) ** 2
    return out


def _scan_grid(lo, hi, scan: tuple[int, int, int]) -> np.ndarray:
    """[K, 3] box coordinates (a m, b m, φ rad) of the coarse scan, at cell centres."""
    spans = ((lo[0], hi[0]), (lo[1], hi[1]), (-math.pi, math.pi))
    axes = [a + (np.arange(k) + 0.5) * (b - a) / k for (a, b), k in zip(spans, scan, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def vturn_path(start, end, *, mags, p: VTurnParams = DEFAULT_PARAMS) -> VTurnPath:
    """The optimal V-turn from pose start [3] to pose end [3] (paper §4.2).

    mags = (|C'| at start, at the switch-back, at end), m per unit s.
    """
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    switch, obj = _optimise_switch(start, end, mags, p)
    ctrl = _leg_controls(start, switch, end, mags)
    return VTurnPath(start=start, end=end, switch=switch, ctrl=ctrl,
                     lengths=_arc_lengths(ctrl, p.n_length), box=switchback_box(start, p),
                     objective=obj)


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
    dig, dump = _check_pose(dig_pose, "dig pose"), dump_machine_pose(dump_pose, p)
    if math.hypot(dig[0] - dump[0], dig[1] - dump[1]) < 1e-3:
        raise InputError("dig and dump points coincide")
    v1 = vturn_path(dump, dig, mags=(p.mag_dump, p.mag_v1, p.mag_dig), p=p)
    v2 = vturn_path(dig, dump, mags=(p.mag_dig, p.mag_v2, p.mag_dump), p=p)
    return v1, v2


# --- dynamics --------------------------------------------------------------------------------


def _leg_loop(length: float, mass: float, approach: bool, p: VTurnParams, record: bool):
    """Integrate M dv/dt = f − μ_r M g over one leg from rest to rest (Eq. acc_model).

    The throttle u ∈ [0, 1] scales the available traction
    f_max(v) = min(traction limit, wheel power / v); a proportional speed
    controller asks for the throttle that reaches the target speed in
    throttle_tau, and u may rise by at most throttle_rate per second. When
    the remaining distance equals the stopping distance v²/(2 a_b), the leg
    ends with one constant deceleration that lands exactly at rest on the
    stop, so the time has no 10 ms quantisation.
    Returns (time s, work J, samples [K, 4] of t, s, v, f or None).
    """
    m_tot = p.mass_vehicle + mass
    c_r = p.rolling_coeff * m_tot * p.g
    dt, a_b = p.dt, p.brake_decel
    v = s = u = t = work = 0.0
    rows = [(0.0, 0.0, 0.0, 0.0)] if record else None
    while True:
        d_rem = length - s
        if v > 0.0 and v * v >= 2.0 * a_b * d_rem:
            return _brake(t, s, v, d_rem, m_tot, c_r, work, rows, dt)
        v_t = p.v_approach if approach and d_rem <= p.approach_len else p.v_cruise
        f_max = min(p.traction_max, p.wheel_power / max(v, 1e-6))
        u_star = min(max((m_tot * (v_t - v) / p.throttle_tau + c_r) / f_max, 0.0), 1.0)
        u = min(u_star, u + p.throttle_rate * dt)
        f = u * f_max
        v_new = max(v + (f - c_r) / m_tot * dt, 0.0)  # static friction holds a machine at rest
        v_mid = 0.5 * (v + v_new)
        s += v_mid * dt
        work += f * v_mid * dt
        v, t = v_new, t + dt
        if rows is not None:
            rows.append((t, s, v, f))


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


# --- the direct model ---------------------------------------------------------------------


def vturn_cost(dig_pose, *, mass: float = 0.0, dump_pose=RECEIVER_POSE,
               p: VTurnParams = DEFAULT_PARAMS) -> VTurnCost:
    """Direct V-turn model for one dig pose (x m, y m, θ rad): optimise, then integrate.

    mass is the load in kg carried on V-turn-2 (V-turn-1 runs empty).
    Costs tens of milliseconds; the search uses models.vturn_table instead.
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
