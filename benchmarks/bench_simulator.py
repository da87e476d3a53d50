"""Reference simulator speed: time per loading on one core (issue 2 goal: median ≤ 20 ms).

    python benchmarks/bench_simulator.py [--loadings N] [--numpy] [--calibration]

Runs random listup poses and random actions on the ten reference piles, in one
process (one core), after a warm-up that compiles the relaxation kernel.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loadings", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--numpy", action="store_true", help="force the NumPy relaxation path")
    ap.add_argument("--calibration", action="store_true",
                    help="also print the calibration table of docs/simulator.md")
    args = ap.parse_args(argv)
    if args.calibration:
        _calibration()

    import models.repose as repose
    from models.listup import listup
    from models.pile import reference_pile
    from models.simulator import simulate

    if args.numpy:
        repose._relax_compiled = None
    rng = np.random.default_rng(args.seed)
    piles = [reference_pile(s) for s in range(10)]
    cands = [listup(h) for h in piles]
    simulate(piles[0], cands[0][0], (1.0, 0.0, 0.5, 0.5))  # warm-up / JIT
    times, masses, worst = [], [], 0.0
    for _ in range(args.loadings):
        k = int(rng.integers(10))
        pose = cands[k][int(rng.integers(len(cands[k])))]
        a = rng.uniform(0.0, 1.0, 4)
        t0 = time.perf_counter()
        r = simulate(piles[k], pose, a)
        times.append(time.perf_counter() - t0)
        masses.append(r.mass)
        # what is timed must conserve soil (the same bound as tests/models/test_simulator.py)
        worst = max(worst, abs(r.balance) / (1e-3 * r.volume + 1e-6))
    ms = np.array(times) * 1e3
    path = "numpy" if repose._relax_compiled is None else "numba"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, relaxation path: {path}")
    print(f"loadings: {args.loadings} (random listup poses and actions, ten piles)")
    print(f"time per loading [ms]: median {statistics.median(ms):.1f}  p90 "
          f"{np.percentile(ms, 90):.1f}  max {ms.max():.1f}   (goal: median <= 20)")
    print(f"mean mass {np.mean(masses) / 1e3:.2f} t")
    print(f"check: soil conserved in every loading (worst |balance| / (1e-3 V + 1e-6 m³) = "
          f"{worst:.3f}, must be <= 1): {worst <= 1.0}")
    return 0 if worst <= 1.0 else 1


def _calibration() -> None:
    """Initial action at the best listup point of each of the ten piles."""
    from models.listup import listup
    from models.pile import reference_pile
    from models.scenario import load_cost
    from models.simulator import A_LOAD_INITIAL, simulate

    best = []
    for seed in range(10):
        hf = reference_pile(seed)
        rs = [simulate(hf, p, A_LOAD_INITIAL) for p in listup(hf)]
        best.append(min(rs, key=lambda r: load_cost(r.mass, r.time, r.work)))
    m = np.array([[r.mass / 1e3, r.time, r.work / 1e6] for r in best])
    print("calibration: a_load = [1, 0, 0.5, 0.5] at the best listup point")
    for name, col, unit in (("M", 0, "t"), ("T", 1, "s"), ("W", 2, "MJ")):
        print(f"  {name}: pile 0 {m[0, col]:.2f} {unit}; ten piles mean {m[:, col].mean():.2f} "
              f"(range {m[:, col].min():.2f}-{m[:, col].max():.2f}) {unit}")


if __name__ == "__main__":
    raise SystemExit(main())
