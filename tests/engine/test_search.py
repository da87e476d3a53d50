import numpy as np
import pytest
from wlplan.engine.evaluators import BatchedEvaluator, SerialEvaluator, run
from wlplan.engine.search import first_argmin, greedy_picks, plan
from wlplan.models.candidates import Settings
from wlplan.models.errors import InputError

from tests.engine.fakes import FakeModel, FakeVTurn, K, candidates, empty_pile

S = Settings()


def reference_q(evaluate, expand, state, depth: int, remaining: int,
                settings: Settings) -> np.ndarray:
    """Eq. (Q) the obvious slow way, one candidate and one rollout at a time (the test oracle).

    ``evaluate(state) -> Candidates`` and ``expand(state, pose, a) -> Heightfield``.
    """
    top = evaluate(state)
    q = top.cost("greedy", settings).copy()
    for i in range(len(top)):
        h = expand(state, top.poses[i], top.a_load[i])
        for level in range(min(depth, remaining) - 1):
            c = evaluate(h)
            cost = c.cost("greedy", settings)
            j = int(np.argmin(cost))
            q[i] += cost[j]
            if level < min(depth, remaining) - 2:
                h = expand(h, c.poses[j], c.a_load[j])
    return q


def evaluator(model, vturn=None, cls=BatchedEvaluator):
    return cls(model, vturn or FakeVTurn(), candidates=candidates)


def test_a_frontier_is_scored_at_once_as_state_by_state_bit_for_bit():
    """greedy_picks: first_argmin of each state's greedy costs, for a whole frontier,
    with states that have no candidate and exact ties among them."""
    from wlplan.models.candidates import Candidates, Settings

    rng = np.random.default_rng(11)
    for w in ((1.0, 1.0, 1.0), (2.0, 1.0, 4.0), (0.3, 7.1, 0.01)):
        s = Settings(weights=w)
        evals = []
        for n in rng.integers(0, 25, 40):
            load = np.column_stack([rng.uniform(0, 6000, n), rng.uniform(5, 20, n),
                                    rng.uniform(1e5, 9e5, n)])
            vturn = rng.uniform(5, 2e6, (n, 4))
            if n > 3:
                load[2], vturn[2] = load[1], vturn[1]  # a tie: the lower index wins
            evals.append(Candidates(rng.normal(size=(n, 3)), rng.uniform(size=(n, 4)),
                                    load, vturn))
        j, cost = greedy_picks(evals, s)
        for k, c in enumerate(evals):
            if len(c) == 0:
                assert j[k] == -1 and cost[k] == 0
                continue
            q = c.cost("greedy", s)
            assert j[k] == first_argmin(q) and cost[k] == q[j[k]]
    j, cost = greedy_picks([Candidates.from_rows(np.zeros((0, 14)))] * 3, Settings())
    assert j.tolist() == [-1] * 3 and cost.tolist() == [0.0] * 3


def test_first_argmin_breaks_ties_on_the_lowest_index():
    assert first_argmin(np.array([3.0, 1.0, 2.0, 1.0])) == 1
    assert first_argmin(np.array([1.0 + 1e-12, 1.0])) == 0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("depth", [2, 3, 4])
def test_tree_follows_eq_q(seed, depth):
    """Every cycle's choice is the argmin of Eq. (Q), computed the obvious slow way."""
    model, horizon = FakeModel(seed), 5
    search = plan(empty_pile(), strategy="tree", depth=depth, horizon=horizon)
    result = run(search, evaluator(model))
    slow = SerialEvaluator(model, FakeVTurn(), candidates=candidates)

    def ev(h):
        from wlplan.engine.search import Evaluate

        return slow.evaluate(Evaluate((h,), S))[0]

    def ex(h, p, a):
        from wlplan.engine.search import Expand

        return slow.expand(Expand((h,), p[None], a[None]))[0]

    state = empty_pile()
    for n, cycle in enumerate(result.cycles):
        q = reference_q(ev, ex, state, depth, horizon - n, S)
        assert cycle.pose[0] == int(np.argmin(q))
        assert cycle.q == pytest.approx(q.min(), rel=1e-12)
        state = ex(state, cycle.pose, cycle.a_load)


def _total(model, result):
    """Sum of one-step greedy costs along the plan: what the plan achieves in the fake."""
    ev = evaluator(model)
    from wlplan.engine.search import Evaluate

    total = 0.0
    for state, c in zip(result.states, result.cycles, strict=False):
        cand = ev.evaluate(Evaluate((state,), S))[0]
        total += cand.cost("greedy", S)[int(c.pose[0])]
    return total


def test_tree_beats_a_myopic_greedy():
    # Candidate 0 is the best loading now but spoils 0 and 1 for good; 1 stays good.
    spoil = np.zeros((K, K))
    spoil[0, 0] = spoil[1, 0] = 3000.0
    model = FakeModel(base=[4000, 3800, 3000, 2900, 2800], spoil=spoil)
    flat = FakeVTurn(slope=0.0)
    greedy = run(plan(empty_pile(), strategy="greedy", horizon=4), evaluator(model, flat))
    assert greedy.cycles[0].pose[0] == 0
    for d in (2, 3, 4):
        tree = run(plan(empty_pile(), strategy="tree", depth=d, horizon=4), evaluator(model, flat))
        assert _total(model, tree) < _total(model, greedy) - 1e-6


@pytest.mark.parametrize("seed", [0, 5])
def test_tree_depth_one_is_greedy(seed):
    a = run(plan(empty_pile(), strategy="tree", depth=1, horizon=6), evaluator(FakeModel(seed)))
    b = run(plan(empty_pile(), strategy="greedy", horizon=6), evaluator(FakeModel(seed)))
    assert [c.pose.tolist() for c in a.cycles] == [c.pose.tolist() for c in b.cycles]


def test_max_loading_ignores_vturn_cost():
    model = FakeModel(base=[3000, 3500, 4000, 4500, 5000], spoil=np.zeros((K, K)))
    steep = FakeVTurn(slope=50.0)  # far candidates are very expensive to drive to
    r = run(plan(empty_pile(), strategy="max-loading", horizon=2), evaluator(model, steep))
    g = run(plan(empty_pile(), strategy="greedy", horizon=2), evaluator(model, steep))
    assert [c.pose[0] for c in r.cycles] == [4, 4]
    assert g.cycles[0].pose[0] != 4


def test_nominal_ignores_loading_performance():
    model = FakeModel(base=[500, 3500, 4000, 4500, 5000], spoil=np.zeros((K, K)))
    r = run(plan(empty_pile(), strategy="nominal", horizon=3, nominal_pile=empty_pile()),
            evaluator(model))
    assert [c.pose[0] for c in r.cycles] == [0, 0, 0]  # nearest, however poor its loads


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("strategy, depth", [("greedy", 1), ("tree", 3), ("nominal", 1)])
def test_serial_and_batched_make_identical_plans(seed, strategy, depth):
    kw = dict(strategy=strategy, depth=depth, horizon=5, nominal_pile=empty_pile())
    a = run(plan(empty_pile(), **kw), evaluator(FakeModel(seed), cls=SerialEvaluator))
    b = run(plan(empty_pile(), **kw), evaluator(FakeModel(seed), cls=BatchedEvaluator))
    for ca, cb in zip(a.cycles, b.cycles, strict=True):
        assert np.array_equal(ca.pose, cb.pose) and np.array_equal(ca.a_load, cb.a_load)
        assert ca.q == cb.q


@pytest.mark.parametrize("depth, horizon", [(1, 15), (4, 15), (4, 5), (15, 15)])
def test_requested_predictions_follow_the_greedy_rollout_count(depth, horizon):
    ev = evaluator(FakeModel(0))
    run(plan(empty_pile(), strategy="tree", depth=depth, horizon=horizon), ev)
    # Per cycle n (remaining r = N - n): K top-level candidates, then for each of the
    # K children a greedy rollout over min(d, r) - 1 levels of K candidates each.
    per_cycle = [K + (min(depth, horizon - n) - 1) * K * K for n in range(horizon)]
    result = run(plan(empty_pile(), strategy="tree", depth=depth, horizon=horizon),
                 evaluator(FakeModel(0)))
    assert [c.predictions for c in result.cycles] == per_cycle
    want = sum(per_cycle)
    assert ev.counters.requested == want
    assert ev.counters.computed < want or depth == 1


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(strategy="tree", depth=6, horizon=5), "exceeds the horizon"),
        (dict(strategy="tree", depth=0, horizon=5), "positive"),
        (dict(strategy="bogus", depth=1, horizon=5), "unknown strategy"),
        (dict(strategy="greedy", depth=2, horizon=5), "depth must be 1"),
        (dict(strategy="greedy", depth=1, horizon=0), "horizon"),
    ],
)
def test_bad_search_knobs(kw, message):
    with pytest.raises(InputError, match=message):
        run(plan(empty_pile(), **kw), evaluator(FakeModel(0)))


def test_candidate_costs_by_hand():
    """The strategies' one-step costs (paper §4.4) for one candidate, written out with the
    paper's characteristic values M0 = 64.4 t / 15, T0 = 694 s / 15, W0 = 15.5 MJ / 15
    and the 5 s dump, independently of Candidates.performance."""
    from wlplan.models.candidates import Candidates

    c = Candidates(poses=np.zeros((2, 3)), a_load=np.zeros((2, 4)),
                   load=np.array([[4000.0, 10.0, 1.0e6], [10.0, 8.0, 0.5e6]]),
                   vturn=np.array([[15.0, 0.15e6, 16.0, 0.16e6], [12.0, 0.1e6, 13.0, 0.1e6]]))
    m0, t0, w0 = 64_400.0 / 15, 694.0 / 15, 15.5e6 / 15
    w = (2.0, 1.0, 4.0)
    s = Settings(weights=w)
    load = [w[0] * m0 / 4000.0 + w[1] * 10.0 / t0 + w[2] * 1.0e6 / w0,
            w[0] * m0 / 50.0 + w[1] * 8.0 / t0 + w[2] * 0.5e6 / w0]  # 10 kg: M_min = 50 kg
    vturn = [w[1] * (15.0 + 16.0) / t0 + w[2] * 0.31e6 / w0,
             w[1] * (12.0 + 13.0) / t0 + w[2] * 0.2e6 / w0]
    dump = w[1] * 5.0 / t0
    np.testing.assert_allclose(c.cost("max-loading", s), load, rtol=1e-12)
    np.testing.assert_allclose(c.cost("nominal", s), vturn, rtol=1e-12)
    np.testing.assert_allclose(c.cost("greedy", s),
                               np.add(np.add(load, vturn), dump), rtol=1e-12)
