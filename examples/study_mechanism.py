"""How tree search d = 4 differs from greedy, pile by pile, from a study's records.

    python examples/study_mechanism.py out/study

Reads the result records of a finished `wlplan run examples/study.toml` (nothing is
recomputed) and prints, per pile set (the paper's ten, seeds 0-9, and seeds 10-19),
means over the piles at N = 15, w = [2, 1, 1], open loop: the executed load per cycle,
the loading time and work per cycle, the V-turn time and work per cycle, the mean dig
x (distance along the face towards the truck side: the receiver is at x = -12 m) and
the bucket mass in the first and last five cycles, for nominal, greedy and tree d = 4;
then on how many piles tree d = 4 digs nearer the truck (lower mean x) than greedy and
has the shorter V-turns; how far ψ's predicted load mass is above the executed one in
the cycles of greedy's and the tree's plans, open and closed loop; and the tree's
paired gain over greedy in closed loop. docs/study/discussion.md quotes its output.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from wlplan.engine.paired import paired_gain
from wlplan.engine.report import load_records, pile_sets

HORIZON = 15
DEFAULT_W = (2.0, 1.0, 1.0)


def _pick(recs, strategy: str, depth: int, closed: bool = False) -> dict:
    return {r.pile: r for r in recs if r.strategy == strategy and r.depth == depth
            and len(r.cycles) == HORIZON and r.closed_loop == closed
            and tuple(r.scenario.weights) == DEFAULT_W}


def _mass_error(rs: list) -> np.ndarray:
    """(predicted − executed) / executed load mass per cycle, mean over the searches [N]."""
    return np.mean([[(c.predicted.load.M_kg - c.executed.load.M_kg) / c.executed.load.M_kg
                     for c in r.cycles] for r in rs], axis=0)


def _row(rs: list) -> list[float]:
    cyc = [c for r in rs for c in r.cycles]
    ex = [c.executed for c in cyc]
    first = [c.executed.load.M_kg for r in rs for c in r.cycles[:5]]
    last = [c.executed.load.M_kg for r in rs for c in r.cycles[-5:]]
    return [np.mean([e.load.M_kg for e in ex]) / 1e3, np.mean([e.load.T_s for e in ex]),
            np.mean([e.load.W_J for e in ex]) / 1e6,
            np.mean([e.vturn1.T_s + e.vturn2.T_s for e in ex]),
            np.mean([e.vturn1.W_J + e.vturn2.W_J for e in ex]) / 1e6,
            np.mean([c.dig_pose.x_m for c in cyc]), np.mean(first) / 1e3, np.mean(last) / 1e3]


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.splitlines()[2].strip(), file=sys.stderr)
        return 2
    recs = load_records(Path(argv[0]))
    heads = ("M/cycle [t]", "load T [s]", "load W [MJ]", "V-turn T [s]", "V-turn W [MJ]",
             "dig x [m]", "M first 5 [t]", "M last 5 [t]")
    for name, members in pile_sets(recs).items():
        sub = [r for r in recs if r.pile in members]
        picks = {s: _pick(sub, s, d) for s, d in (("nominal", 1), ("greedy", 1), ("tree", 4))}
        common = sorted(set.intersection(*(set(p) for p in picks.values())), key=str)
        print(f"{name}: {len(common)} piles, N = {HORIZON}, open loop, w = [2, 1, 1]")
        print(f"  {'':10s}" + "".join(f"{h:>15s}" for h in heads))
        for s, by_pile in picks.items():
            print(f"  {s:10s}" + "".join(f"{v:15.3f}" for v in _row([by_pile[p] for p in common])))
        g, t = picks["greedy"], picks["tree"]
        nearer = sum(_row([t[p]])[5] < _row([g[p]])[5] for p in common)
        shorter = sum(_row([t[p]])[3] < _row([g[p]])[3] for p in common)
        lighter = sum(_row([t[p]])[0] < _row([g[p]])[0] for p in common)
        print(f"  tree d=4 against greedy: digs nearer the truck on {nearer}, shorter V-turns "
              f"on {shorter}, lighter buckets on {lighter} of {len(common)} piles")
        for s, d in (("greedy", 1), ("tree", 4)):
            for closed in (False, True):
                rs = list(_pick(sub, s, d, closed).values())
                if rs:
                    e = _mass_error(rs)
                    print(f"  {s} d={d} {'closed' if closed else 'open'} loop: ψ's load mass "
                          f"over the executed, cycles 1-5 {np.mean(e[:5]):+.1%}, 6-10 "
                          f"{np.mean(e[5:10]):+.1%}, 11-15 {np.mean(e[10:]):+.1%}")
        gc, tc = _pick(sub, "greedy", 1, True), _pick(sub, "tree", 4, True)
        both = sorted(set(gc) & set(tc), key=str)
        if both:
            pg = paired_gain(np.array([tc[p].objective.executed for p in both]),
                             np.array([gc[p].objective.executed for p in both]))
            print(f"  closed loop, tree d=4 over greedy, executed: {pg.text()} "
                  f"(tree wins {pg.x_wins} / greedy {pg.y_wins} of {pg.n})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
