"""Reference simulator speed: time per loading on one core (issue 2 goal: median ≤ 20 ms).

    python benchmarks/bench_simulator.py [--loadings N] [--numpy] [--calibration]

Runs random listup poses and random actions on the ten reference piles, in one
process (one core), after a warm-up that compiles the relaxation kernel. What
is timed is also checked (exit 1 if not): finite results, soil conserved, and
loads a calibrated simulator gives at a fresh face.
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
    if args.loadings < 1:
        ap.error(f"--loadings must be >= 1, got {args.loadings}")  # nothing timed, nothing checked
    if args.calibration:
        _calibration()

    import wlplan.models.repose as repose
    from wlplan.models.listup import listup
    from wlplan.models.pile import reference_pile
    from wlplan.models.simulator import simulate

    if args.numpy:
        repose._relax_compiled = None
    rng = np.random.default_rng(args.seed)
    piles = [reference_pile(s) for s in range(10)]
    cands = [listup(h) for h in piles]
    simulate(piles[0], cands[0][0], (1.0, 0.0, 0.5, 0.5))  # warm-up / JIT
    times, results = [], []
    for _ in range(args.loadings):
        k = int(rng.integers(10))
        pose = cands[k][int(rng.integers(len(cands[k])))]
        a = rng.uniform(0.0, 1.0, 4)
        t0 = time.perf_counter()
        r = simulate(piles[k], pose, a)
        times.append(time.perf_counter() - t0)
        results.append(r)
    ms = np.array(times) * 1e3
    ok, checks = _check(results)
    path = "numpy" if repose._relax_compiled is None else "numba"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, relaxation path: {path}")
    print(f"loadings: {args.loadings} (random listup poses and actions, ten piles)")
    print(f"time per loading [ms]: median {statistics.median(ms):.1f}  p90 "
          f"{np.percentile(ms, 90):.1f}  max {ms.max():.1f}   (goal: median <= 20)")
    print(f"mean mass {np.mean([r.mass for r in results]) / 1e3:.2f} t")
    print(f"check: soil conserved in every loading and plausible loads ({checks}): {ok}")
    return 0 if ok else 1


# Every loading here is at an untouched face of a reference pile (the piles are never
# dug), where the calibration of tests/models/test_simulator.py puts the best loading at
# 3.5-5.2 t; random actions there averaged 4.9 t over 2,000 loadings (single ones
# 2.6-5.2 t), so a mean outside the band means the timed simulator is not the calibrated
# one, and a zero load means it did not dig at all.
MASS_BAND_KG = (3500.0, 5200.0)


def _check(results) -> tuple[bool, str]:
    """Whether what was timed is right, and the figures that say so, for the check line."""
    from wlplan.models.simulator import DEFAULT_PARAMS

    mtw = np.array([(r.mass, r.time, r.work, r.balance, r.volume) for r in results])
    # max(0.0, nan) is 0.0, and a NaN slips through comparisons as easily: every verdict
    # below requires `finite`, so a NaN or inf anywhere fails the check
    finite = bool(np.isfinite(mtw).all())
    balance = np.abs(mtw[:, 3]) / (1e-3 * mtw[:, 4] + 1e-6)  # bound of test_simulator.py
    worst = float(balance.max()) if finite else float("nan")
    conserved = finite and bool((balance <= 1.0).all())
    cap = DEFAULT_PARAMS.capacity * DEFAULT_PARAMS.density
    loaded = finite and bool(((mtw[:, 0] > 0) & (mtw[:, 0] <= cap * (1 + 1e-9))).all())
    mean = float(mtw[:, 0].mean())
    in_band = finite and MASS_BAND_KG[0] <= mean <= MASS_BAND_KG[1]
    timed = finite and bool(((mtw[:, 1] > 0) & (mtw[:, 2] >= 0)).all())
    text = (f"all M, T, W, balance finite: {finite}; worst |balance| / (1e-3 V + 1e-6 m³) "
            f"{worst:.3f} <= 1: {conserved}; every M in (0, {cap / 1e3:.2f}] t: {loaded}; "
            f"mean M {mean / 1e3:.2f} t in {MASS_BAND_KG[0] / 1e3:.1f}-"
            f"{MASS_BAND_KG[1] / 1e3:.1f} t: {in_band}; T > 0 and W >= 0: {timed}")
    return finite and conserved and loaded and in_band and timed, text


def _calibration() -> None:
    """Initial action at the best listup point of each of the ten piles."""
    from wlplan.models.listup import listup
    from wlplan.models.pile import reference_pile
    from wlplan.models.scenario import load_cost
    from wlplan.models.simulator import A_LOAD_INITIAL, simulate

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
