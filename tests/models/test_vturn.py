
"""V-turn model (paper §4.2): spline conditions, switch-back boxes, dynamics sanity."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline
from scipy.optimize import minimize
from wlplan.models.driveline import engine_power
from wlplan.models.errors import InputError
from wlplan.models.vturn import (
    DEFAULT_PARAMS,
    best_branch,
    dump_machine_pose,
    leg_profile,
    leg_time_work,
    path_time_work,
    spline_control_points,
    vturn_branches,
    vturn_cost,
    vturn_paths,
    vturn_paths_branches,
)
from wlplan.models.vturn.optimiser import _objective, _powell
from wlplan.models.vturn.paths import _KNOTS, _box_frame, _Energy, _search_arrays

P = DEFAULT_PARAMS


@pytest.fixture(scope="module")
def cost():
    return vturn_cost((1.0, 2.0, math.radians(80)), mass=4300.0)


def _spline(ctrl):
    return BSpline(_KNOTS, ctrl, 3)


def test_spline_meets_end_conditions_checked_by_scipy():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q0, q1 = rng.normal(0, 10, 2), rng.normal(0, 10, 2)
        a0, a1 = rng.uniform(-np.pi, np.pi, 2)
        d0, d1 = np.array([np.cos(a0), np.sin(a0)]), np.array([np.cos(a1), np.sin(a1)])
        spl = _spline(spline_control_points(q0, d0, q1, d1, 10.0, 30.0))
        np.testing.assert_allclose(spl(0.0), q0, atol=1e-9)
        np.testing.assert_allclose(spl(1.0), q1, atol=1e-9)
        np.testing.assert_allclose(spl.derivative()(0.0), 10.0 * d0, atol=1e-9)
        np.testing.assert_allclose(spl.derivative()(1.0), 30.0 * d1, atol=1e-9)
        np.testing.assert_allclose(spl.derivative(2)(0.0), 0.0, atol=1e-9)
        np.testing.assert_allclose(spl.derivative(2)(1.0), 0.0, atol=1e-9)


def _unit(theta):
    return np.array([np.cos(theta), np.sin(theta)])


def test_vturn_pieces_meet_positions_tangents_and_flat_ends(cost):
    d = cost.details
    for path in (d.v1, d.v2):
        rev, fwd = (_spline(c) for c in path.ctrl)
        sw = path.switch
        # reverse piece: travel opposite to the machine heading at both ends
        ends = [(rev, 0.0, path.start[:2], -_unit(path.start[2])),
                (rev, 1.0, sw[:2], -_unit(sw[2])),
                (fwd, 0.0, sw[:2], _unit(sw[2])),
                (fwd, 1.0, path.end[:2], _unit(path.end[2]))]
        for spl, s, q, direction in ends:
            np.testing.assert_allclose(spl(s), q, atol=1e-6)
            tangent = spl.derivative()(s)
            np.testing.assert_allclose(tangent / np.linalg.norm(tangent), direction, atol=1e-6)
            np.testing.assert_allclose(spl.derivative(2)(s), 0.0, atol=1e-6)


def test_endpoints_are_dump_and_dig(cost):
    d = cost.details
    dump = dump_machine_pose((-12.0, -3.0, math.radians(-30)))
    np.testing.assert_allclose(d.v1.start, dump)
    np.testing.assert_allclose(d.v1.end, [1.0, 2.0, math.radians(80)])
    np.testing.assert_allclose(d.v2.start, d.v1.end)
    np.testing.assert_allclose(d.v2.end, dump)


def test_switchbacks_lie_inside_their_boxes(cost):
    for path in (cost.details.v1, cost.details.v2):
        o, e_rev = path.start[:2], -_unit(path.start[2])
        e_lat = np.array([-e_rev[1], e_rev[0]])
        rel = path.switch[:2] - o
        a, b = rel @ e_rev, rel @ e_lat
        assert P.box_offset - 1e-9 <= a <= P.box_offset + P.box_side + 1e-9
        assert abs(b) <= P.box_side / 2 + 1e-9
        # the corners returned for plotting describe the same box
        corner_a = (path.box - o) @ e_rev
        np.testing.assert_allclose(sorted(set(corner_a.round(9))),
                                   [P.box_offset, P.box_offset + P.box_side])


def test_farther_dig_point_costs_more_time():
    near = vturn_cost((-4.0, 1.0, math.pi / 2))
    far = vturn_cost((7.0, 5.0, math.pi / 2))
    assert far.t1 + far.t2 > near.t1 + near.t2
    assert far.w1 + far.w2 > near.w1 + near.w2


def test_heavier_load_costs_more_v2_work(cost):
    path = cost.details.v2
    works = [path_time_work(path, m, approach_end=False)[1] for m in (0.0, 2000.0, 5000.0)]
    assert works[0] < works[1] < works[2]
    assert cost.w1 == vturn_cost((1.0, 2.0, math.radians(80)), mass=0.0).w1  # V1 runs empty


def test_direct_model_is_deterministic(cost):
    again = vturn_cost((1.0, 2.0, math.radians(80)), mass=4300.0)
    assert (cost.t1, cost.w1, cost.t2, cost.w2) == (again.t1, again.w1, again.t2, again.w2)


@settings(max_examples=30, deadline=None)
@given(length=st.floats(0.5, 40.0), mass=st.floats(0.0, 8000.0), approach=st.booleans())
def test_leg_physics_invariants(length, mass, approach):
    prof = leg_profile(length, mass, approach=approach)
    m_tot = P.mass_vehicle + mass
    # over a rest-to-rest leg, positive work >= rolling resistance x distance
    assert prof.work >= P.rolling_coeff * m_tot * P.g * length * (1 - 1e-9)
    target = np.where(approach & (length - prof.s <= P.approach_len), P.v_approach, P.v_cruise)
    assert (prof.v <= 1.02 * target + 1e-12).all()
    assert prof.v[0] == 0.0 and prof.v[-1] == 0.0  # at rest at both stops
    assert prof.s[-1] == pytest.approx(length, abs=1e-9)
    assert (prof.v >= 0).all()
    assert (prof.time, prof.work) == leg_time_work(length, mass, approach=approach)


def test_traction_respects_traction_and_engine_power_limits():
    prof = leg_profile(20.0, 5000.0)
    assert prof.f.max() <= P.traction_max + 1e-6
    drive = (P.v_couple, P.stall_ratio, P.coupling, P.gear_eff)
    # f is set from the speed at the start of each 10 ms step: allow that step's change
    drawn = [engine_power(f, v, *drive) for f, v in zip(prof.f, prof.v, strict=True)]
    assert max(drawn) <= P.engine_power * 1.02
    # the converter never delivers more than the engine gives: wheel power <= engine power
    assert (prof.f * prof.v).max() <= P.engine_power * P.gear_eff * 1.02


def test_vturn_work_is_the_engine_work_through_the_driveline():
    """Issue 17: a typical cycle's two V-turns draw 0.5–0.7 MJ (paper ≈ 0.62 MJ)."""
    c = vturn_cost((1.0, 1.2, math.radians(90.0)), mass=4000.0)
    assert 0.5e6 <= c.w1 + c.w2 <= 0.7e6
    prof = leg_profile(20.0, 4000.0)
    wheel = float(np.sum(np.maximum(prof.f[1:], 0.0) * prof.v[1:] * np.diff(prof.t)))
    assert 1.2 * wheel <= prof.work <= 3.0 * wheel  # the converter's slip, not a free lunch


@pytest.mark.parametrize("kwargs, match", [
    ({"dig_pose": (float("nan"), 1.0, 0.0)}, "finite"),
    ({"dig_pose": (1.0, 2.0)}, "shape"),
    ({"dig_pose": (1.0, 2.0, 1.5), "mass": -1.0}, "mass"),
    ({"dig_pose": (1.0, 2.0, 1.5), "mass": float("nan")}, "mass"),
    ({"dig_pose": (-12.0, -3.0, 1.5)}, "coincide"),
])
def test_bad_input_is_an_input_error(kwargs, match):
    with pytest.raises(InputError, match=match):
        vturn_cost(**kwargs)


def test_bad_leg_input():
    with pytest.raises(InputError):
        leg_time_work(-1.0)
    with pytest.raises(InputError):
        leg_time_work(float("inf"))


# --- the switch-back search -------------------------------------------------------------

DUMP = dump_machine_pose((-12.0, -3.0, math.radians(-30)))
V1_MAGS = (P.mag_dump, P.mag_v1, P.mag_dig)


def test_compiled_objective_equals_numpy_reference():
    end = np.array([-3.0, 2.0, math.radians(60)])
    coef, prm, base = _search_arrays(DUMP, end, V1_MAGS, P)
    energy = _Energy.build(DUMP, end, V1_MAGS, P)
    o, e_rev, e_lat = _box_frame(DUMP)
    prm[12], prm[13] = base + 2.0, 0.3  # a sector centre and half-width
    for u in np.random.default_rng(1).uniform(-3, 3, (10, 3)):
        a, b = prm[10] + prm[11] * math.sin(u[0]), prm[11] * math.sin(u[1])
        phi = prm[12] + prm[13] * math.sin(u[2])
        q = o + a * e_rev + b * e_lat
        h = _unit(phi)
        cone = sum(min(h @ (t[:2] - q) / np.linalg.norm(t[:2] - q), 0.0) ** 2 for t in (DUMP, end))
        want = energy(q[None], np.array([phi]))[0] + 1e4 * cone
        assert _objective(coef, prm, *u) == pytest.approx(want, rel=1e-12)


def test_compiled_powell_follows_scipy_powell_step_for_step():
    """The Numba port of SciPy's Powell (with its bracket and Brent) takes the same path."""
    coef, prm, base = _search_arrays(DUMP, np.array([-5.0, 2.0, math.radians(62)]), V1_MAGS, P)
    for k in (2, 9, 10):
        prm[12], prm[13] = base - math.pi + (2 * k + 1) * math.pi / 12, math.pi / 12
        x0 = np.array([0.3, -0.5, 0.0])
        ref = minimize(lambda u, prm=prm: _objective(coef, prm, u[0], u[1], u[2]), x0,
                       method="Powell", options={"xtol": P.xtol, "ftol": P.ftol, "maxfev": 4000})
        x, f, nfev = _powell(coef, prm, x0, P.xtol, P.ftol, 4000)
        assert (f, nfev) == (ref.fun, ref.nfev)
        np.testing.assert_array_equal(x, ref.x)


def test_vturn_is_the_best_branch_and_branches_keep_their_sectors():
    dig = np.array([-5.0, 2.0, math.radians(62)])  # two V shapes nearly tie here
    branches = vturn_branches(DUMP, dig, mags=V1_MAGS)
    assert [b.sector for b in branches] == list(range(P.sectors))
    # What the model uses (vturn_paths): no branch scores lower, the lowest sector on a tie.
    for path, among in zip(vturn_paths(dig), vturn_paths_branches(dig), strict=True):
        low = min(b.objective for b in among)
        assert path.objective == low
        assert path.sector == min(b.sector for b in among if b.objective == low)
    tied = [dataclasses.replace(b, objective=1.0) for b in branches[2:5]]
    assert best_branch(tied[::-1]).sector == 4 and best_branch(tied).sector == 2
    _, e_rev, _ = _box_frame(DUMP)
    width = 2 * math.pi / P.sectors
    for b in branches:  # heading relative to the box, measured from its reverse axis − π
        rel = (b.switch[2] - math.atan2(e_rev[1], e_rev[0]) + math.pi) % (2 * math.pi)
        assert b.sector * width - 1e-9 <= rel <= (b.sector + 1) * width + 1e-9
    best = min(b.objective for b in branches)
    times = [path_time_work(b, 0.0, approach_end=True)[0] for b in branches
             if b.objective < 1.03 * best]
    assert max(times) - min(times) > 1.0  # near-equal objectives, over a second apart in time
