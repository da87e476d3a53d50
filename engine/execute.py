"""Plans executed in the reference simulator: open-loop replay and closed-loop replanning."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from wlplan.engine.search import (
    Cycle,
    Plan,
    Settings,
    check_search,
    cycle_of,
    decide,
    resolve_settings,
)
from wlplan.models.heightfield import Heightfield
from wlplan.models.simulator import simulate


@dataclass(frozen=True)
class Executed:
    """One cycle as the simulator executed it."""

    load: np.ndarray  # [3] M kg, T s, W J of the loading
    vturn: np.ndarray  # [4] t1 s, w1 J, t2 s, w2 J (V-turn-2 with the executed load)
    after: Heightfield | None  # the pile after the loading (None once dropped, engine.finish)


def execute(hf: Heightfield, cycle: Cycle, vturn) -> Executed:
    """Run one planned cycle's loading in the simulator and cost its V-turns."""
    r = simulate(hf, cycle.pose, cycle.a_load)
    top = getattr(getattr(vturn, "grid", None), "mass", (np.inf,))[-1]
    v = vturn.lookup(cycle.pose[None], np.array([min(r.mass, top)]))
    return Executed(np.array([r.mass, r.time, r.work]),
                    np.array([v[0][0], v[1][0], v[2][0], v[3][0]]), r.heightfield)


def replay(initial: Heightfield, cycles: list[Cycle], vturn) -> list[Executed]:
    """Open loop: the plan's poses and actions replayed from the initial pile."""
    out, hf = [], initial
    for c in cycles:
        e = execute(hf, c, vturn)
        out.append(e)
        hf = e.after
    return out


def closed_loop(
    initial: Heightfield, vturn, *, strategy: str, depth: int = 1, horizon: int = 15,
    settings: Settings | None = None, nominal_pile: Heightfield | None = None, on_cycle=None,
):
    """Closed loop: every cycle replans from the pile as the simulator left it.

    A generator like :func:`engine.search.plan`; returns (Plan of the decisions
    with their predictions, the executed cycles).
    """
    check_search(strategy, depth, horizon)
    settings = yield from resolve_settings(strategy, settings or Settings(), nominal_pile)
    hf, cycles, states, executed = initial, [], [initial], []
    for n in range(horizon):
        d = yield from decide(hf, strategy=strategy, depth=depth, remaining=horizon - n,
                              settings=settings)
        cycles.append(cycle_of(d))
        e = execute(hf, cycles[-1], vturn)
        executed.append(e)
        hf = e.after
        states.append(hf)
        if on_cycle is not None:
            on_cycle(n + 1)
    return Plan(cycles, states), executed
