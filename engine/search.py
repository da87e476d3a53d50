"""Look-ahead tree search with greedy rollouts (paper §4.4, Algorithm 1, Eq. Q).

The search is written as generators that *yield batched requests* and receive
the answers, so the same code runs against a serial evaluator, a batched
in-process one, or the distributed engine, which advances many searches at
once and merges their requests. It never calls a model per candidate:

* :class:`Evaluate` — "evaluate every candidate at these pile states": for each
  state, its ``listup`` candidates, their loading actions (optimal, or the
  nominal strategy's fixed one), predicted M/T/W and V-turn costs.
* :class:`Expand` — "expand these (state, candidate) pairs" with Φ.

Drive a generator with :func:`engine.evaluators.run`. The answers and the settings
they depend on are :class:`models.candidates.Candidates` and
:class:`models.candidates.Settings`.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field

import numpy as np
from wlplan.models.candidates import Candidates, Settings, greedy_cost
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield

STRATEGIES = ("nominal", "max-loading", "greedy", "tree")
# A reference pile holds ≈ 164 m³, ≈ 55 full buckets: a horizon beyond this bound cannot
# be planned on any pile of the map, and refusing it up front saves a job hours of
# compute before it fails.
MAX_HORIZON = 1000
_TIE = 1e-9  # relative: costs this close count as equal, so last-bit float noise between
#              batched and one-at-a-time evaluation cannot flip a decision


@dataclass(frozen=True)
class Evaluate:
    """Request: evaluate all candidates at each of ``states``."""

    states: tuple[Heightfield, ...]
    settings: Settings


@dataclass(frozen=True)
class Expand:
    """Request: the pile after loading ``states[k]`` at ``poses[k]`` with ``a_load[k]``."""

    states: tuple[Heightfield, ...]
    poses: np.ndarray  # [K, 3] (x m, y m, θ rad)
    a_load: np.ndarray  # [K, 4]


@dataclass(frozen=True)
class Decision:
    """One planning step: the chosen candidate and the look-ahead values of all."""

    index: int  # chosen row of ``candidates``
    candidates: Candidates
    q: np.ndarray  # [I] Eq. Q value of every candidate (or the strategy's one-step cost)
    child: Heightfield | None  # the predicted next pile, when the search already expanded it
    predictions: int = 0  # (state, candidate) pairs this step asked for (SPEC §4)


@dataclass(frozen=True)
class Cycle:
    """One planned loading cycle (predicted)."""

    pose: np.ndarray  # [3]
    a_load: np.ndarray  # [4]
    load: np.ndarray  # [3] predicted M kg, T s, W J
    vturn: np.ndarray  # [4] t1 s, w1 J, t2 s, w2 J
    q: float  # Eq. Q value of the chosen candidate
    n_candidates: int
    predictions: int = 0  # requested predictions of this cycle's decision


@dataclass(frozen=True)
class Plan:
    """Output of Algorithm 1: the cycles and the predicted piles H_1..H_{N+1}."""

    cycles: list[Cycle]
    states: list[Heightfield] = field(repr=False)


def first_argmin(q: np.ndarray) -> int:
    """Lowest index among the minima of ``q`` (ties within 1e-9 relative)."""
    q = np.asarray(q, dtype=np.float64)
    lo = float(np.min(q))
    return int(np.flatnonzero(q <= lo + _TIE * max(abs(lo), 1.0))[0])


def greedy_picks(evals: list[Candidates], settings: Settings) -> tuple[np.ndarray, np.ndarray]:
    """Per state of a frontier: the index of its greedy candidate (−1 where it has
    none) [K] and that candidate's cost [K] (0 where none): ``first_argmin`` of
    ``Candidates.cost("greedy")`` state by state, bit for bit, computed for the whole
    frontier at once (the coordinator scores every state a search is answered)."""
    sizes = np.fromiter((len(c) for c in evals), np.int64, len(evals))
    j, best = np.full(len(evals), -1), np.zeros(len(evals))
    has = sizes > 0
    if not has.any():
        return j, best
    cost = greedy_cost(np.concatenate([c.load for c in evals]),
                       np.concatenate([c.vturn for c in evals]), settings)
    starts = (np.cumsum(sizes) - sizes)[has]
    lo = np.minimum.reduceat(cost, starts)
    ok = np.flatnonzero(cost <= np.repeat(lo + _TIE * np.maximum(np.abs(lo), 1.0),
                                          sizes[has]))
    first = ok[np.searchsorted(ok, starts)]
    j[has], best[has] = first - starts, cost[first]
    return j, best


def check_search(strategy: str, depth: int, horizon: int) -> None:
    """Validate a search's knobs; InputError naming the problem."""
    if strategy not in STRATEGIES:
        raise InputError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
    if not isinstance(horizon, int) or horizon < 1:
        raise InputError(f"horizon N must be a positive integer, got {horizon!r}")
    if horizon > MAX_HORIZON:
        raise InputError(f"horizon N = {horizon} is more than {MAX_HORIZON} loading cycles "
                         "(a pile runs out of dig candidates long before)")
    if not isinstance(depth, int) or depth < 1:
        raise InputError(f"depth d must be a positive integer, got {depth!r}")
    if depth > horizon:
        raise InputError(f"depth d = {depth} exceeds the horizon N = {horizon}")
    if strategy != "tree" and depth != 1:
        raise InputError(f"strategy {strategy!r} looks one loading ahead: depth must be 1")


def decide(
    state: Heightfield, *, strategy: str, depth: int, remaining: int, settings: Settings
) -> Generator[Evaluate | Expand, list, Decision]:
    """One planning step of Algorithm 1 from ``state`` with ``remaining`` cycles left.

    For ``tree``: Eq. (Q) — each candidate's own cost plus the cost of a greedy
    continuation for min(d, remaining) − 1 more loadings, evaluated level by
    level over all candidates at once.
    """
    (top,) = yield Evaluate((state,), settings)
    if len(top) == 0:
        raise InputError(f"no dig candidates left on the pile inside the dig region with "
                         f"{remaining} cycle(s) still to plan (fewer cycles, or a larger "
                         "region, would fit this pile)")
    one_step = "greedy" if strategy == "tree" else strategy
    q = top.cost(one_step, settings).astype(np.float64)
    levels = min(depth, remaining) - 1 if strategy == "tree" else 0
    child, count = None, len(top)
    if levels > 0:
        children = yield Expand((state,) * len(top), top.poses, top.a_load)
        rollout, asked = yield from _rollout(list(children), levels, settings)
        q, count = q + rollout, count + asked
    i = first_argmin(q)
    if levels > 0:
        child = children[i]
    return Decision(i, top, q, child, count)


def _rollout(frontier: list[Heightfield], levels: int, settings: Settings):
    """Greedy continuation cost [K] for ``levels`` more loadings from each frontier pile,
    and the number of predictions asked for."""
    total, asked = np.zeros(len(frontier)), 0
    penalty = settings.weights[0] * settings.norm.M0 / settings.norm.M_min  # an empty bucket
    for level in range(levels):
        evals = yield Evaluate(tuple(frontier), settings)
        asked += sum(len(c) for c in evals)
        j, cost = greedy_picks(evals, settings)
        total += np.where(j >= 0, cost, penalty)
        picks = [(c.poses[i], c.a_load[i]) if i >= 0 else None
                 for c, i in zip(evals, j.tolist(), strict=True)]
        if level == levels - 1:
            break
        alive = [k for k, pk in enumerate(picks) if pk is not None]
        if not alive:
            break
        nxt = yield Expand(
            tuple(frontier[k] for k in alive),
            np.array([picks[k][0] for k in alive]),
            np.array([picks[k][1] for k in alive]),
        )
        for k, h in zip(alive, nxt, strict=True):
            frontier[k] = h
    return total, asked


def plan(
    initial: Heightfield,
    *,
    strategy: str,
    depth: int = 1,
    horizon: int = 15,
    settings: Settings | None = None,
    nominal_pile: Heightfield | None = None,
    on_cycle=None,
) -> Generator[Evaluate | Expand, list, Plan]:
    """Algorithm 1 over ``horizon`` cycles from ``initial`` (open-loop, on predictions).

    ``on_cycle(n)``, if given, is called after each cycle (a progress bar, say).
    """
    check_search(strategy, depth, horizon)
    settings = yield from resolve_settings(strategy, settings or Settings(), nominal_pile)
    state, cycles, states = initial, [], [initial]
    for n in range(horizon):
        d = yield from decide(state, strategy=strategy, depth=depth, remaining=horizon - n,
                              settings=settings)
        cycles.append(cycle_of(d))
        if d.child is not None:
            state = d.child
        else:
            c = d.candidates
            (state,) = yield Expand((state,), c.poses[d.index : d.index + 1],
                                    c.a_load[d.index : d.index + 1])
        states.append(state)
        if on_cycle is not None:
            on_cycle(n + 1)
    return Plan(cycles, states)


def cycle_of(d: Decision) -> Cycle:
    c, i = d.candidates, d.index
    return Cycle(c.poses[i].copy(), c.a_load[i].copy(), c.load[i].copy(), c.vturn[i].copy(),
                 float(d.q[i]), len(c), d.predictions)


def resolve_settings(strategy: str, settings: Settings, nominal_pile: Heightfield | None):
    """The nominal strategy's fixed action, found once on the noise-free nominal pile.

    It is the optimal action (Eq. 10) at the nominal pile's candidate with the
    lowest V-turn cost: what a site would configure once for its standard pile
    and then leave alone.
    """
    if strategy != "nominal" or settings.fixed_action is not None:
        return settings
    if nominal_pile is None:
        from wlplan.models.pile import reference_pile

        nominal_pile = reference_pile(None)
    free = Settings(settings.weights, settings.norm, settings.region, None)
    (c,) = yield Evaluate((nominal_pile,), free)
    if len(c) == 0:
        raise InputError("the nominal pile has no dig candidates inside the dig region")
    i = first_argmin(c.cost("nominal", free))
    return Settings(settings.weights, settings.norm, settings.region,
                    tuple(float(v) for v in c.a_load[i]))
