"""Benchmark the V-turn model and its look-up table (docs/vturn.md, docs/benchmarks.md).

Measures, in one run on this machine:
1. the direct model's cost per pose (models.vturn.vturn_cost);
2. the table build time with --workers processes (full default grid);
3. the look-up cost per pose in a batch;
4. table vs direct model on random off-grid poses inside the table's region
   (median and max relative error of t1, w1, t2, w2, and the share of poses
   with any of the four over 3 %, also for x >= 0 m, away from the receiver).
Then checks (exit 1 if one fails): the look-up at grid nodes against the direct
model recomputed there (all nodes of --quick's tiny grid, 24 of the full one),
at every node against the table's stored node optima, and (full run only) the
off-node medians against the 1 % goal.

    python benchmarks/bench_vturn.py              # full: ~1-3 min on 2 cores
    python benchmarks/bench_vturn.py --quick      # tiny grid, a few poses: seconds
    python benchmarks/bench_vturn.py --no-build --poses 1000 --seed 5
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wlplan.models.vturn import vturn_cost  # noqa: E402
from wlplan.models.vturn_table import DEFAULT_GRID, TableGrid, VTurnTable, build_table  # noqa: E402


def _direct(task) -> tuple[float, float, float, float]:
    pose, mass = task
    c = vturn_cost(pose, mass=mass)
    return c.t1, c.w1, c.t2, c.w2


def random_queries(grid: TableGrid, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n uniform random poses [n, 3] and masses [n] kg strictly inside the grid's box."""
    rng = np.random.default_rng(seed)
    lo = np.array([grid.x[0], grid.y[0], grid.theta[0], grid.mass[0]])
    hi = np.array([grid.x[-1], grid.y[-1], grid.theta[-1], grid.mass[-1]])
    q = lo + rng.random((n, 4)) * (hi - lo)
    return q[:, :3], q[:, 3]


def bench_direct(n: int) -> float:
    poses, masses = random_queries(DEFAULT_GRID, n, seed=1)
    t0 = time.perf_counter()
    for pose, m in zip(poses, masses, strict=True):
        vturn_cost(pose, mass=m)
    return (time.perf_counter() - t0) / n


def bench_build(grid: TableGrid, workers: int) -> float:
    t0 = time.perf_counter()
    table = build_table(grid=grid, workers=workers, progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        table.save(Path(tmp) / "vturn_table.zarr")
    return time.perf_counter() - t0


def bench_lookup(table: VTurnTable, batch: int, repeats: int) -> float:
    poses, masses = random_queries(table.grid, batch, seed=2)
    table.lookup(poses, masses)  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        table.lookup(poses, masses)
    return (time.perf_counter() - t0) / (repeats * batch)


def bench_accuracy(table: VTurnTable, n: int, workers: int, seed: int = 3) -> dict:
    poses, masses = random_queries(table.grid, n, seed=seed)
    with ProcessPoolExecutor(max_workers=workers) as ex:
        direct = np.array(list(ex.map(_direct, list(zip(poses, masses, strict=True)),
                                      chunksize=2)))
    looked = np.column_stack(table.lookup(poses, masses))
    rel = np.abs(looked - direct) / np.abs(direct)
    return {"rel": rel, "poses": poses, "masses": masses, "direct": direct, "table": looked}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny grid and few poses (a smoke test)")
    ap.add_argument("--workers", type=int, default=2, help="processes for build and accuracy")
    ap.add_argument("--poses", type=int, default=200, help="random poses for the accuracy check")
    ap.add_argument("--seed", type=int, default=3, help="seed of the accuracy check's poses")
    ap.add_argument("--no-build", action="store_true", help="skip the full-grid build timing")
    args = ap.parse_args(argv)

    from _machine import machine_line  # here: examples/ import this module's helpers

    print(machine_line())
    n_direct = 3 if args.quick else 20
    print(f"direct model: {bench_direct(n_direct) * 1e3:.1f} ms/pose (mean of {n_direct})")

    if args.quick:
        grid = TableGrid.regular(x=(-1, 1, 2), y=(1, 2, 2), theta_deg=(80, 100, 2),
                                 mass=(0, 4000, 2))
        print(f"build, tiny {grid.shape} grid, {args.workers} workers: "
              f"{bench_build(grid, args.workers):.1f} s")
        table = build_table(grid=grid, workers=args.workers, progress=False)
        n_poses = 4
    else:
        if not args.no_build:
            secs = bench_build(DEFAULT_GRID, args.workers)
            print(f"build, full {DEFAULT_GRID.shape} grid, {args.workers} workers: "
                  f"{secs:.1f} s ({secs / 60:.2f} min; goal <= 5 min)")
        table = VTurnTable.open_or_build(workers=args.workers)
        n_poses = args.poses

    for batch in (100, 1000, 10000):
        us = bench_lookup(table, batch, repeats=20) * 1e6
        print(f"lookup, batch {batch:5d}: {us:.3f} us/pose (goal <= 10 us)")

    acc = bench_accuracy(table, n_poses, args.workers, args.seed)
    rel = acc["rel"] * 100
    print(f"table vs direct on {n_poses} random off-grid poses, seed {args.seed} "
          f"(relative error, %):")
    for k, name in enumerate(("t1", "w1", "t2", "w2")):
        print(f"  {name}: median {np.median(rel[:, k]):.3f}  p95 {np.percentile(rel[:, k], 95):.3f}"
              f"  max {rel[:, k].max():.3f}  (> 3 %: {(rel[:, k] > 3).sum()})")
    miss, far = (rel > 3).any(axis=1), acc["poses"][:, 0] >= 0.0
    print(f"  poses with any of the four > 3 %: {miss.sum()} / {len(miss)}; "
          f"with x >= 0 m: {miss[far].sum()} / {far.sum()}")
    for i in np.argsort(-rel.max(axis=1))[:min(3, miss.sum())]:
        p, k = acc["poses"][i], int(np.argmax(rel[i]))
        print(f"  miss: {('t1', 'w1', 't2', 'w2')[k]} {rel[i, k]:.1f} % at x={p[0]:.2f} m, "
              f"y={p[1]:.2f} m, theta={math.degrees(p[2]):.1f} deg, "
              f"mass={acc['masses'][i]:.0f} kg")
    # Correctness, not speed: at the nodes the look-up must give the direct model's values
    # it was built from (to 1.5e-3, docs/vturn.md), and off the nodes the 1 % median goal.
    g = table.grid
    nodes = g.poses()
    node_mass = np.resize(np.asarray(g.mass), len(nodes))
    # (1) against the direct model itself, recomputed here: every pose node at every mass
    # node of the tiny grid (16 calls); a seeded sample of the full grid's 2,842 nodes
    if args.quick:
        pick = np.repeat(np.arange(len(nodes)), len(g.mass))
        pick_mass = np.tile(np.asarray(g.mass), len(nodes))
    else:
        rng = np.random.default_rng(args.seed)
        pick = rng.choice(len(nodes), size=24, replace=False)
        pick_mass = np.asarray(g.mass)[rng.integers(len(g.mass), size=len(pick))]
    want_direct = np.array([_direct((nodes[i], m)) for i, m in zip(pick, pick_mass,
                                                                 strict=True)])
    got_direct = np.column_stack(table.lookup(nodes[pick], pick_mass))
    direct_err = float(np.max(np.abs(got_direct - want_direct) / np.abs(want_direct)))
    ok_direct = direct_err <= 1.5e-3  # NaN fails too
    # (2) at every node against the node optima the table stores (the direct model's, as
    # built): catches a look-up that takes another branch at a node (docs/vturn.md)
    got = np.column_stack(table.lookup(nodes, node_mass))
    im = np.searchsorted(np.asarray(g.mass), node_mass)
    ijk = np.unravel_index(np.arange(len(nodes)), g.shape[:3])
    want = np.column_stack([table.t1[ijk], table.w1[ijk], table.t2[(*ijk, im)],
                            table.w2[(*ijk, im)]])
    node_err = float(np.max(np.abs(got - want) / np.abs(want)))
    ok_nodes = node_err <= 1.5e-3
    ok_median = args.quick or bool((np.median(rel, axis=0) <= 1.0).all())
    print(f"check: look-up at {len(pick)} (node, mass node) pairs equals the direct model "
          f"vturn_cost (max rel. {direct_err:.1e}, must be <= 1.5e-3): {ok_direct}; "
          f"at all {len(nodes)} nodes equals the table's stored node optima (max rel. "
          f"{node_err:.1e}, must be <= 1.5e-3): {ok_nodes}; off-node medians <= 1 %: "
          f"{'not checked (--quick grid)' if args.quick else ok_median}")
    return 0 if ok_direct and ok_nodes and ok_median else 1


if __name__ == "__main__":
    sys.exit(main())
