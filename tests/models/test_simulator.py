import functools
import itertools
import math

import numpy as np
import pytest
import wlplan.models.repose as repose
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.repose import max_slope, relax, relax_numpy
from wlplan.models.scenario import load_cost
from wlplan.models.simulator import A_LOAD_INITIAL, simulate

TAN_REPOSE = math.tan(math.radians(32.0))


@functools.cache
def pile(seed):
    return reference_pile(seed)


# Without Numba, relax *is* relax_numpy: comparing them would test nothing.
_NEEDS_NUMBA = pytest.mark.skipif(repose._relax_compiled is None,
                                  reason="Numba not installed: one relaxation path only")


def cost(r):
    return float(load_cost(r.mass, r.time, r.work))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 9),
    x=st.floats(-5.0, 8.0),
    y=st.floats(0.3, 2.5),
    heading_deg=st.floats(40.0, 140.0),
    a=st.tuples(*[st.floats(0.0, 1.0)] * 4),
)
def test_soil_is_conserved(seed, x, y, heading_deg, a):
    r = simulate(pile(seed), (x, y, math.radians(heading_deg)), a)
    assert abs(r.balance) <= 1e-3 * r.volume + 1e-6
    assert r.volume <= 3.0 + 1e-9 and r.mass >= 0 and r.time > 0 and r.work >= 0


@pytest.mark.parametrize("k, a", [(2, A_LOAD_INITIAL), (7, (0.2, 0.5, 0.1, 0.3))])
def test_disturbed_area_is_at_repose(k, a):
    hf = pile(1)
    r = simulate(hf, listup(hf)[k], a)
    changed = np.abs(r.heightfield.z - hf.z) > 1e-6
    assert changed.any()
    iy, ix = np.nonzero(changed)
    box = r.heightfield.z[iy.min() - 1 : iy.max() + 2, ix.min() - 1 : ix.max() + 2]
    assert max_slope(box, cell=hf.cell).max() <= TAN_REPOSE + 0.05


def test_calibration_at_the_best_listup_point():
    """Issue 2: 3.5–5.2 t, 8–20 s, 0.3–0.8 MJ (paper: ≈ 4.3 t, 13 s, 0.41 MJ)."""
    hf = pile(0)
    results = [simulate(hf, p, A_LOAD_INITIAL) for p in listup(hf)]
    best = min(results, key=cost)
    assert 3500 <= best.mass <= 5200
    assert 8.0 <= best.time <= 20.0
    assert 0.3e6 <= best.work <= 0.8e6


def test_simulator_is_deterministic():
    hf = pile(3)
    p = listup(hf)[5]
    a, b = simulate(hf, p, (0.4, 0.3, 0.6, 0.2)), simulate(hf, p, (0.4, 0.3, 0.6, 0.2))
    assert (a.mass, a.time, a.work) == (b.mass, b.time, b.work)
    assert np.array_equal(a.heightfield.z, b.heightfield.z)


def test_initial_action_thrusts_deep_without_lift():
    r = simulate(pile(0), listup(pile(0))[6], A_LOAD_INITIAL, trace=True)
    z_edge = r.trace["z"]
    # Any rise of the edge comes from the curl alone (bucket radius 1.2 m): no boom lift.
    from wlplan.models.simulator import DEFAULT_PARAMS as P

    a0 = math.radians(P.edge_angle0_deg)
    curl_rise = P.radius * (np.sin(a0 + r.trace["phi"]) - math.sin(a0))
    assert np.allclose(z_edge, curl_rise, atol=1e-9)
    assert r.trace["s"].max() > 1.2  # it got deep into the pile


# --- the planning problem is real ------------------------------------------------

ACTIONS = list(
    itertools.product([0.2, 0.5, 0.8, 1.0], [0, 0.5, 1.0], [0, 0.3, 0.6, 1.0], [0, 0.5, 1])
)


@pytest.fixture(scope="module")
def places():
    """An untouched face, a pose next to a dug pocket, and a pile corner (pile 0)."""
    hf = pile(0)
    fresh = listup(hf)[6]
    dug = hf
    for _ in range(2):  # dig a pocket with two loadings at the same place
        q = listup(dug)
        dug = simulate(dug, q[np.argmin(np.abs(q[:, 0] - fresh[0]))], A_LOAD_INITIAL).heightfield
    q = listup(dug)
    pocket = q[np.argmin(np.abs(q[:, 0] - (fresh[0] + 1.0)))]
    edge = listup(hf, region=None)
    corner = edge[np.argmin(np.hypot(edge[:, 0] + 6.0, edge[:, 1] - 1.0))]  # toe corner (-6, 1)
    return {"fresh": (hf, fresh), "pocket": (dug, pocket), "corner": (hf, corner)}


def test_loaded_mass_depends_on_the_action(places):
    hf, pose = places["fresh"]
    mass = [simulate(hf, pose, a).mass for a in ACTIONS]
    assert (max(mass) - min(mass)) >= 0.3 * max(mass)


def test_same_action_differs_between_places(places):
    costs = [cost(simulate(hf, p, A_LOAD_INITIAL)) for hf, p in places.values()]
    assert max(costs) >= 1.15 * min(costs)


def test_best_action_differs_between_places(places):
    best = {
        name: min(ACTIONS, key=lambda a, hf=hf, p=p: cost(simulate(hf, p, a)))
        for name, (hf, p) in places.items()
    }
    assert len(set(best.values())) == 3, best


def test_a_loading_changes_the_next_one():
    hf = pile(0)
    p = listup(hf)[6]
    after = simulate(hf, p, A_LOAD_INITIAL).heightfield
    assert not np.array_equal(after.z, hf.z)
    assert len(listup(after)) >= 12


# --- edges and bad input --------------------------------------------------------------


def test_no_soil_ahead_gives_zero_mass():
    hf = pile(0)
    r = simulate(hf, (0.0, -3.0, math.radians(-90.0)), A_LOAD_INITIAL)  # facing away
    assert r.mass == 0.0 and r.time > 0 and np.isfinite(r.work)
    assert np.array_equal(r.heightfield.z, hf.z)


@pytest.mark.parametrize(
    "pose, a, message",
    [
        ((40.0, 0.0, 1.5), A_LOAD_INITIAL, "off the map"),
        ((0.0, 1.2, math.nan), A_LOAD_INITIAL, "finite"),
        ((0.0, 1.2, 1.5), (1.0, 0.0, 0.5), "4 values"),
        ((0.0, 1.2, 1.5), (1.0, 0.0, 0.5, 1.5), r"\[0, 1\]"),
        ((0.0, 1.2, 1.5), (1.0, math.nan, 0.5, 0.5), "finite"),
    ],
)
def test_bad_input_is_refused(pose, a, message):
    with pytest.raises(InputError, match=message):
        simulate(pile(0), pose, a)


def test_nan_or_misshapen_heightfields_never_reach_the_simulator():
    z = pile(0).z.copy()
    z[5, 5] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        Heightfield(z, pile(0).origin)
    with pytest.raises(InputError, match="2-D"):
        Heightfield(z[0], pile(0).origin)


@_NEEDS_NUMBA
def test_compiled_and_numpy_relaxation_agree_on_a_local_collapse():
    # A steep mound on a wide repose-stable slope: after the first sweeps only a small
    # front still moves, so both paths shrink their sweep to it, and must agree exactly.
    y, x = np.mgrid[0:120, 0:160] * 0.1
    z = np.maximum(2.0 - 0.5 * TAN_REPOSE * np.hypot(x - 8.0, y - 6.0), 0.0)
    z[55:62, 75:83] += 1.2
    a, na = relax(z, cell=0.1)
    b, nb = relax_numpy(z, cell=0.1)
    assert na == nb > 3 and np.allclose(a, b, atol=1e-12)
    assert a.sum() == pytest.approx(z.sum(), rel=1e-12)
    assert max_slope(a, cell=0.1).max() <= TAN_REPOSE + 0.011


@_NEEDS_NUMBA
def test_compiled_and_numpy_relaxation_agree():
    rng = np.random.default_rng(0)
    z = np.maximum(rng.normal(0.5, 0.6, size=(40, 50)), 0.0)
    a, na = relax(z, cell=0.1)
    b, nb = relax_numpy(z, cell=0.1)
    assert na == nb and np.allclose(a, b, atol=1e-12)
    assert a.sum() == pytest.approx(z.sum(), rel=1e-12)
    assert max_slope(a, cell=0.1).max() <= TAN_REPOSE + 0.011
