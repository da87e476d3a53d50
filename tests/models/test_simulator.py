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

TAN_REPOSE = math.tan(math.radians(32.0))  # static angle


@functools.cache
def pile(seed):
    return reference_pile(seed)


# Without Numba, relax *is* relax_numpy: comparing them would test nothing.
_NEEDS_NUMBA = pytest.mark.skipif(repose._relax_compiled is None,
                                  reason="Numba not installed: one relaxation path only")


def cost(r):
    return float(load_cost(r.mass, r.time, r.work))


def prism(height: float, *, slope_deg: float = 30.0) -> Heightfield:
    """A noise-free trapezoidal pile of ``height`` m on the reference map, its front toe
    along y = 1 m (the face a bucket heading +y digs into at x = 1 m)."""
    x = -16 + 0.1 * (np.arange(320) + 0.5)
    y = -6 + 0.1 * (np.arange(180) + 0.5)
    X, Y = np.meshgrid(x, y)
    d = np.minimum.reduce([X + 6, 12 - X, Y - 1, 10 - Y])
    z = np.clip(d * math.tan(math.radians(slope_deg)), 0, height)
    return Heightfield(z.astype(np.float32), (float(x[0]), float(y[0])))


FACE = (1.0, 1.0, math.pi / 2)  # dig pose at the toe of prism()'s front face


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 9),
    x=st.floats(-5.0, 8.0),
    y=st.floats(0.3, 2.5),
    heading_deg=st.floats(40.0, 140.0),
    a=st.tuples(*[st.floats(0.0, 1.0)] * 4),
)
def test_soil_is_conserved(seed, x, y, heading_deg, a):
    """Pile before = pile after (cut, apron, settling) + bucket, to 0.1 % of the bucket."""
    r = simulate(pile(seed), (x, y, math.radians(heading_deg)), a)
    assert abs(r.balance) <= 1e-3 * r.volume + 1e-6
    assert r.volume <= 3.0 + 1e-9 and r.mass >= 0 and r.time > 0 and r.work >= 0


@pytest.mark.parametrize("k, a", [(2, A_LOAD_INITIAL), (7, (0.2, 0.5, 0.1, 0.3))])
def test_dug_faces_settle_no_steeper_than_a_fresh_face(k, a):
    """Hysteresis: the disturbed area comes to rest at the 30° dynamic angle, below the
    32° static angle of repose the fresh pile may stand at."""
    hf = pile(1)
    r = simulate(hf, listup(hf)[k], a)
    changed = np.abs(r.heightfield.z - hf.z) > 1e-6
    assert changed.any()
    # cells that moved and whose 8 neighbours moved too: slopes within moved soil
    inner = changed.copy()
    for dy, dx in itertools.product((-1, 0, 1), repeat=2):
        inner &= np.roll(np.roll(changed, dy, axis=0), dx, axis=1)
    slope = max_slope(r.heightfield.z, cell=hf.cell)[inner]
    assert inner.sum() > 100 and slope.max() <= math.tan(math.radians(30.0)) + 0.02


def test_calibration_at_the_best_listup_point():
    """Issue 17: the initial action on a fresh reference face loads 3.6–4.6 t (paper's
    nominal 4.0 t) in 10–20 s with 0.3–0.8 MJ (paper: 13.1–17.3 s, 0.41–0.63 MJ)."""
    hf = pile(0)
    results = [simulate(hf, p, A_LOAD_INITIAL) for p in listup(hf)]
    best = min(results, key=cost)
    assert 3600 <= best.mass <= 4600
    assert 10.0 <= best.time <= 20.0
    assert 0.3e6 <= best.work <= 0.8e6


def test_simulator_is_deterministic():
    hf = pile(3)
    p = listup(hf)[5]
    a, b = simulate(hf, p, (0.4, 0.3, 0.6, 0.2)), simulate(hf, p, (0.4, 0.3, 0.6, 0.2))
    assert (a.mass, a.time, a.work) == (b.mass, b.time, b.work)
    assert np.array_equal(a.heightfield.z, b.heightfield.z)


def test_initial_action_thrusts_deep_without_lift():
    r = simulate(pile(0), listup(pile(0))[6], A_LOAD_INITIAL, trace=True)
    assert (r.trace["lift"] == 0.0).all()  # p1 = 1: the sensed force never reaches F_ref
    assert r.trace["curl"].max() > 0.0
    assert r.trace["s_edge"].max() > 1.5  # it got deep into the pile


def test_loaded_mass_grows_with_the_face_below_two_metres():
    """Penetration by force balance, fill from the face: no fixed reach, no plateau."""
    heights = np.round(np.arange(0.6, 2.0, 0.1), 2)
    mass = [simulate(prism(h), FACE, A_LOAD_INITIAL).mass for h in heights]
    assert all(b > a for a, b in zip(mass, mass[1:], strict=False)), dict(
        zip(heights, mass, strict=True))
    assert mass[-1] > 1.5 * mass[0]


def test_a_good_action_on_a_tall_face_nearly_fills_the_heaped_bucket():
    """The heap's run-off lets a good loading approach, not routinely hit, 3.0 m³."""
    r = simulate(prism(2.4), FACE, (0.5, 0.08, 0.93, 0.95))
    assert 0.95 * 3.0 <= r.volume <= 3.0
    assert simulate(prism(2.4), FACE, A_LOAD_INITIAL).volume < 0.97 * 3.0


def test_a_face_dug_again_and_again_costs_time_and_work():
    """Six loadings at one spot: each takes longer and more work than the first."""
    hf, target = pile(0), listup(pile(0))[6]
    runs = []
    for _ in range(6):
        q = listup(hf)
        r = simulate(hf, q[int(np.argmin(np.linalg.norm(q[:, :2] - target[:2], axis=1)))],
                     A_LOAD_INITIAL)
        runs.append(r)
        hf = r.heightfield
    assert min(r.time for r in runs[2:]) > runs[0].time + 0.5
    assert np.mean([r.work for r in runs[2:]]) > runs[0].work


def test_spill_lands_in_front_of_the_face_and_costs_the_next_loading_traction():
    hf = prism(1.8)
    r = simulate(hf, FACE, A_LOAD_INITIAL)
    assert r.spilled > 0.1
    x, y = hf.cell_centres()
    front = (y < 1.0)[:, None] & (np.abs(x - 1.0) < 1.3)[None, :]
    added = float((r.heightfield.z - hf.z)[front].sum()) * hf.cell**2
    assert added > 0.05  # an apron on the floor before the toe
    clean = simulate(hf, FACE, A_LOAD_INITIAL, trace=True)
    z = hf.z.copy()
    z[(y < 0.95)[:, None] & (y > -4.0)[:, None] & (np.abs(x - 1.0) < 1.5)[None, :]] += 0.2
    loose = simulate(hf.with_z(z), FACE, A_LOAD_INITIAL, trace=True)  # tyres on 20 cm spoil
    assert loose.trace["traction"].max() < 0.8 * clean.trace["traction"].max()


def test_flanks_standing_beside_the_cut_resist_it():
    """A slot's walls load the side crescents (McKyes' side wedges): more dig force at
    the same cut than in a straight face."""
    from wlplan.models.digging import _resistance
    from wlplan.models.simulator import _DU, _LANE, DEFAULT_PARAMS

    k = DEFAULT_PARAMS.kernel()
    lanes = int(round(DEFAULT_PARAMS.width / _LANE)) + 2 * k.n_flank
    u = -3.4 + _DU * np.arange(200)
    face = np.clip(u * math.tan(math.radians(30.0)), 0.0, 1.8)[:, None] * np.ones(lanes)
    slot = face.copy()
    slot[:, : k.n_flank] += 1.0  # walls 1 m higher on both sides of the bucket
    slot[:, -k.n_flank :] += 1.0
    scratch = np.zeros(64)
    f_face, _ = _resistance(face, -3.4, _DU, 1.5, 0.2, k, scratch)
    f_slot, _ = _resistance(slot, -3.4, _DU, 1.5, 0.2, k, scratch)
    assert f_slot > 1.1 * f_face


# --- the answer is smooth in the action ----------------------------------------------


def test_m_t_w_change_smoothly_along_the_action():
    """Continuous intake and events located within the step: along each a_load
    component in steps of 0.01 (the others at the initial guess), M, T and W each
    change by at most 0.5 % on >= 99 % of steps (two poses here;
    examples/action_smoothness.py measures twenty)."""
    hf = pile(4)
    grid = np.round(np.arange(0.0, 1.0 + 1e-9, 0.01), 2)
    rel = []
    for pose in (listup(hf)[3], listup(hf)[9]):
        for component in range(4):
            mtw = []
            for g in grid:
                a = np.array(A_LOAD_INITIAL)
                a[component] = g
                r = simulate(hf, pose, a)
                mtw.append((r.mass, r.time, r.work))
            mtw = np.array(mtw)
            rel.append(np.abs(np.diff(mtw, axis=0)) / mtw[:-1])
    rel = np.concatenate(rel)
    assert ((rel <= 0.005).mean(axis=0) >= 0.99).all(), (rel <= 0.005).mean(axis=0)


# --- the planning problem is real ------------------------------------------------

ACTIONS = list(
    itertools.product([0.0, 0.5, 1.0], [0, 1.0], [0, 0.5, 1.0], [0, 0.5, 1])
)


@pytest.fixture(scope="module")
def places():
    """An untouched face, a pose next to a dug pocket, and a pile corner (pile 0)."""
    hf = pile(0)
    fresh = listup(hf)[6]
    dug = hf
    for _ in range(3):  # dig a pocket with three loadings at the same place
        q = listup(dug)
        dug = simulate(dug, q[np.argmin(np.abs(q[:, 0] - fresh[0]))], A_LOAD_INITIAL).heightfield
    q = listup(dug)
    pocket = q[np.argmin(np.abs(q[:, 0] - fresh[0]))]
    edge = listup(hf, region=None)
    corner = edge[np.argmin(np.hypot(edge[:, 0] + 6.0, edge[:, 1] - 1.0))]  # toe corner (-6, 1)
    return {"fresh": (hf, fresh), "pocket": (dug, pocket), "corner": (hf, corner)}


def test_the_action_moves_mass_time_and_work(places):
    hf, pose = places["fresh"]
    rs = [simulate(hf, pose, a) for a in ACTIONS]
    for key in ("mass", "time", "work"):
        v = [getattr(r, key) for r in rs]
        assert (max(v) - min(v)) >= 0.1 * max(v), key


def test_same_action_differs_between_places(places):
    costs = [cost(simulate(hf, p, A_LOAD_INITIAL)) for hf, p in places.values()]
    assert max(costs) >= 1.03 * min(costs)  # fresh face, pocket, corner differ by ≈ 5 %


def test_best_action_differs_between_places(places):
    best = {
        name: min(ACTIONS, key=lambda a, hf=hf, p=p: cost(simulate(hf, p, a)))
        for name, (hf, p) in places.items()
    }
    assert len(set(best.values())) >= 2, best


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
