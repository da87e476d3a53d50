"""What look-ahead buys with a perfect world model: greedy against tree search, both
planning in the reference simulator itself (docs/study/discussion.md).

    python examples/oracle_lookahead.py [--piles 0-9] [--depth 4] [--horizon 15] [--jobs 2]

The world model is the oracle (`models.world_model.OracleWorldModel`) with one
action, SPEC's initial guess a0 = [1, 0, 0.5, 0.5], at every candidate: predictions
are the simulator's own loadings, so a plan's predicted objective is its executed
one and the searches differ only in where they dig. Greedy (d = 1) and tree search
at ``--depth`` plan each pile over ``--horizon`` cycles (w = [2, 1, 1], the
reference site, the shipped V-turn table); the script prints each pile's Σ wᵀP and
the paired gain of the tree over greedy with its 95 % confidence interval (paired
t, engine.paired). Piles run in ``--jobs`` processes; the result does not depend
on it.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _piles(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def search(task: tuple[int, str, int, int]) -> tuple[int, str, float, list[float], float]:
    """(pile, strategy, Σ wᵀP, per-cycle loaded mass in t, seconds) of one oracle search."""
    from wlplan.engine.evaluators import BatchedEvaluator, run
    from wlplan.engine.search import plan
    from wlplan.models.candidates import Settings
    from wlplan.models.pile import reference_pile
    from wlplan.models.scenario import NORMALISATION, WEIGHTS, performance
    from wlplan.models.simulator import A_LOAD_INITIAL
    from wlplan.models.vturn_table import VTurnTable
    from wlplan.models.world_model import OracleWorldModel

    pile, strategy, depth, horizon = task
    t0 = time.perf_counter()
    model = OracleWorldModel(actions=np.asarray(A_LOAD_INITIAL, np.float64)[None])
    evaluator = BatchedEvaluator(model, VTurnTable.open_or_build(progress=False))
    result = run(plan(reference_pile(pile), strategy=strategy, depth=depth, horizon=horizon,
                      settings=Settings()), evaluator)
    load = np.array([c.load for c in result.cycles])
    vturn = np.array([c.vturn for c in result.cycles])
    p = performance(load, vturn, NORMALISATION)
    objective = float(sum(p.values()).sum(axis=0) @ np.asarray(WEIGHTS))
    return pile, strategy, objective, list(load[:, 0] / 1e3), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--piles", default="0-9", help="reference pile seeds, A-B (default 0-9)")
    ap.add_argument("--depth", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=15)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    from wlplan.engine.paired import paired_gain

    piles = _piles(args.piles)
    tasks = [(p, s, d, args.horizon) for p in piles
             for s, d in (("tree", args.depth), ("greedy", 1))]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            done = list(pool.map(search, tasks))
    else:
        done = [search(t) for t in tasks]
    obj = {(p, s): o for p, s, o, _, _ in done}
    mass = {(p, s): m for p, s, _, m, _ in done}
    print(f"oracle world model (the simulator, action a0), N = {args.horizon}, "
          f"w = [2, 1, 1]; {sum(t for *_, t in done):.0f} s of search")
    print(f" pile   greedy   tree d={args.depth}   gain   greedy M [t]   tree M [t]")
    for p in piles:
        g, t = obj[(p, "greedy")], obj[(p, "tree")]
        print(f"{p:5d} {g:8.3f} {t:10.3f} {100 * (g - t) / g:+6.2f} % "
              f"{sum(mass[(p, 'greedy')]):12.1f} {sum(mass[(p, 'tree')]):12.1f}")
    pg = paired_gain(np.array([obj[(p, "tree")] for p in piles]),
                     np.array([obj[(p, "greedy")] for p in piles]))
    print(f"tree d={args.depth} over greedy: {pg.text()} (paired t, 95 %), "
          f"tree wins {pg.x_wins} / greedy wins {pg.y_wins} of {pg.n} piles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
