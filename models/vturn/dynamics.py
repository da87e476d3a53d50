"""V-turn dynamics: each leg integrated from rest to rest (paper Eq. acc_model).

``M_tot dv/dt = f − μ_r M_tot g`` with ``C_r = μ_r M_tot g``; the work is what the
engine spends on that traction through the torque converter and gearbox
(:mod:`models.driveline`). The integration loop is compiled by Numba where installed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from wlplan.models.driveline import engine_power, max_force
from wlplan.models.errors import InputError
from wlplan.models.jit import jit
from wlplan.models.vturn.params import DEFAULT_PARAMS, VTurnParams


@dataclass(frozen=True)
class LegProfile:
    """Speed and traction force along one leg, from rest to rest."""

    t: np.ndarray  # [K] s since the leg started
    s: np.ndarray  # [K] m travelled along the leg
    v: np.ndarray  # [K] m/s, speed (>= 0; direction is the leg's gear)
    f: np.ndarray  # [K] N, traction force (negative while braking)
    time: float  # s, leg duration
    work: float  # J, ∫ P_in(f, v) dt, the engine work the tractive force draws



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
    t, w, _ = _leg_loop(float(length), check_mass(mass), approach, p, record=False)
    return t, w


def leg_profile(length: float, mass: float = 0.0, *, approach: bool = False,
                p: VTurnParams = DEFAULT_PARAMS) -> LegProfile:
    """Speed and force profile of one leg (for plots like the paper's Fig. 7)."""
    if not (math.isfinite(length) and length > 0):
        raise InputError(f"leg length must be positive and finite, got {length}")
    t, w, rows = _leg_loop(float(length), check_mass(mass), approach, p, record=True)
    return LegProfile(t=rows[:, 0], s=rows[:, 1], v=rows[:, 2], f=rows[:, 3], time=t, work=w)


def path_time_work(path, mass: float, *, approach_end: bool,
                   p: VTurnParams = DEFAULT_PARAMS) -> tuple[float, float]:
    """(time s, work J) of a whole V-turn (a VTurnPath): reverse leg then forward leg,
    each rest to rest."""
    t_r, w_r = leg_time_work(path.lengths[0], mass, p=p)
    t_f, w_f = leg_time_work(path.lengths[1], mass, approach=approach_end, p=p)
    return t_r + t_f, w_r + w_f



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



def check_mass(mass) -> float:
    m = float(mass)
    if not math.isfinite(m) or m < 0:
        raise InputError(f"load mass must be finite and >= 0 kg, got {mass}")
    return m

