"""The objective (paper Eqs. 1, 10) in its two forms, and the candidate row codec."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from wlplan.models.candidates import Candidates, Settings
from wlplan.models.scenario import DUMP_TIME, load_cost

_pos = st.floats(0.0, 2e4)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(*[_pos] * 7), min_size=1, max_size=5),
       st.tuples(*[st.floats(0.0, 10.0)] * 3).filter(any))
def test_the_two_forms_of_the_objective_agree(rows, w):
    """A candidate's greedy cost (summed P per subtask, the search's form) is load_cost of
    the cycle's mass and its total time and work (the form the result records use)."""
    a = np.array(rows)
    c = Candidates(np.zeros((len(a), 3)), np.zeros((len(a), 4)), a[:, :3], a[:, 3:])
    t = a[:, 1] + a[:, 3] + a[:, 5] + DUMP_TIME
    work = a[:, 2] + a[:, 4] + a[:, 6]
    np.testing.assert_allclose(c.cost("greedy", Settings(weights=w)),
                               load_cost(a[:, 0], t, work, weights=w), rtol=1e-12, atol=1e-12)


def test_candidate_rows_round_trip_bit_for_bit():
    rng = np.random.default_rng(0)
    c = Candidates(*(rng.normal(size=(3, n)) for n in (3, 4, 3, 4)))
    back = Candidates.from_rows(c.to_rows())
    for name in ("poses", "a_load", "load", "vturn"):
        assert np.array_equal(getattr(back, name), getattr(c, name))
    assert c.to_rows().shape == (3, 14) and len(Candidates.from_rows(np.zeros((0, 14)))) == 0


def test_greedy_cost_is_the_summed_performance_bit_for_bit():
    """Candidates.cost("greedy") adds the subtasks' P without stacking them: the same
    numbers as sum(performance(...).values()) @ w to the last bit, tiny masses included."""
    import numpy as np
    from wlplan.models.candidates import Candidates, Settings
    from wlplan.models.scenario import NORMALISATION, performance

    rng = np.random.default_rng(7)
    n = 2000
    load = np.column_stack([rng.uniform(0, 6000, n), rng.uniform(5, 20, n),
                            rng.uniform(1e5, 9e5, n)])
    load[:50, 0] = rng.uniform(0, NORMALISATION.M_min, 50)  # under M_min: clipped
    load[50:60] = 0.0
    vturn = np.column_stack([rng.uniform(5, 40, n), rng.uniform(1e5, 2e6, n),
                             rng.uniform(5, 40, n), rng.uniform(1e5, 2e6, n)])
    c = Candidates(np.zeros((n, 3)), np.zeros((n, 4)), load, vturn)
    for w in ((1.0, 1.0, 1.0), (2.0, 1.0, 4.0), (2.0, 4.0, 1.0), (0.3, 7.1, 0.01)):
        s = Settings(weights=w)
        ref = sum(performance(load, vturn, s.norm).values()) @ np.asarray(w)
        assert np.array_equal(c.cost("greedy", s), ref)
        for a, k in ((0, 1), (0, 3), (0, 17), (5, 13), (301, 17)):  # a state's rows alone,
            # and anywhere in a frontier's (engine.search.greedy_picks scores them at once)
            part = Candidates(c.poses[a:a + k], c.a_load[a:a + k], load[a:a + k].copy(),
                              vturn[a:a + k].copy())
            assert np.array_equal(part.cost("greedy", s), ref[a:a + k])
