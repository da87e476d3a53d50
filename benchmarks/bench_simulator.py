"""Reference simulator speed: time per loading on one core, against a baseline commit.

    python benchmarks/bench_simulator.py [--loadings N] [--numpy] [--calibration]
                                         [--baseline REV]

Runs random listup poses and random actions on the ten reference piles, in one
process (one core), after a warm-up that compiles the kernels. What is timed is
also checked (exit 1 if not): finite results, soil conserved (apron included),
and loads in the range a calibrated simulator gives at fresh faces.

``--baseline REV`` times the same loadings with the simulator of git revision
REV (checked out into a temporary ``git worktree``, imported in a subprocess
ahead of the installed package) and prints the ratio: the simulator issue's
speed goal is at most 3× the commit before simulator v2 (``--baseline 7e01dd5``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

import numpy as np
from _baseline import baseline_path
from _machine import machine_line

# The timing protocol, run by this process and by the baseline's (stdin: the loadings).
_TIMER = r"""
import json, sys, time
import numpy as np
from wlplan.models.pile import reference_pile
from wlplan.models.simulator import simulate
spec = json.load(sys.stdin)
piles = {s: reference_pile(s) for s in set(spec["pile"])}
simulate(piles[spec["pile"][0]], spec["pose"][0], spec["action"][0])  # warm-up, JIT
out = []
for s, pose, a in zip(spec["pile"], spec["pose"], spec["action"]):
    t0 = time.perf_counter()
    r = simulate(piles[s], pose, a)
    out.append([time.perf_counter() - t0, r.mass, r.time, r.work, r.balance, r.volume])
json.dump(out, sys.stdout)
"""


def loadings(n: int, seed: int) -> dict:
    """n random (pile seed 0-9, listup pose, uniform a_load) as JSON-ready lists."""
    from wlplan.models.listup import listup
    from wlplan.models.pile import reference_pile

    rng = np.random.default_rng(seed)
    cands = {s: listup(reference_pile(s)) for s in range(10)}
    spec = {"pile": [], "pose": [], "action": []}
    for _ in range(n):
        s = int(rng.integers(10))
        spec["pile"].append(s)
        spec["pose"].append(cands[s][int(rng.integers(len(cands[s])))].tolist())
        spec["action"].append(rng.uniform(0.0, 1.0, 4).tolist())
    return spec


def run_timer(spec: dict, *, pythonpath: str | None = None, numpy_relax: bool = False):
    """[N, 6] seconds, M, T, W, balance, volume of each loading, in a fresh process."""
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    code = _TIMER
    if numpy_relax:
        code = "import wlplan.models.repose as _r; _r._relax_compiled = None\n" + code
    proc = subprocess.run([sys.executable, "-c", code], input=json.dumps(spec), env=env,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"timing run failed:\n{proc.stderr[-2000:]}")
    return np.array(json.loads(proc.stdout))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loadings", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--numpy", action="store_true", help="force the NumPy relaxation path")
    ap.add_argument("--calibration", action="store_true",
                    help="also print the calibration table of docs/simulator.md")
    ap.add_argument("--baseline", metavar="REV", default=None,
                    help="also time git revision REV's simulator on the same loadings")
    args = ap.parse_args(argv)
    if args.loadings < 1:
        ap.error(f"--loadings must be >= 1, got {args.loadings}")  # nothing timed, nothing checked
    if args.calibration:
        _calibration()
    spec = loadings(args.loadings, args.seed)
    rows = run_timer(spec, numpy_relax=args.numpy)
    ms = rows[:, 0] * 1e3
    ok, checks = _check(rows)
    path = "numpy" if args.numpy else "numba"
    print(machine_line(f"relaxation path: {path}"))
    print(f"loadings: {args.loadings} (random listup poses and actions, ten piles)")
    print(f"time per loading [ms]: median {statistics.median(ms):.1f}  p90 "
          f"{np.percentile(ms, 90):.1f}  max {ms.max():.1f}")
    print(f"mean mass {rows[:, 1].mean() / 1e3:.2f} t")
    print(f"check: soil conserved in every loading and plausible loads ({checks}): {ok}")
    if args.baseline:
        with baseline_path(args.baseline) as path:
            base = run_timer(spec, pythonpath=path, numpy_relax=args.numpy)
        ratio = statistics.median(ms) / statistics.median(base[:, 0] * 1e3)
        fast = ratio <= 3.0
        print(f"baseline {args.baseline}: median {statistics.median(base[:, 0]) * 1e3:.1f} ms "
              f"per loading; this / baseline = {ratio:.2f}")
        print(f"check: a loading costs at most 3x the baseline's: {fast}")
        ok = ok and fast
    return 0 if ok else 1


# Random poses and actions at untouched faces of the reference piles load 1.9-4.7 t
# (docs/simulator.md); a mean outside this band means the timed simulator is not the
# calibrated one, and a zero load means it did not dig at all.
MASS_BAND_KG = (3000.0, 4800.0)


def _check(rows) -> tuple[bool, str]:
    """Whether what was timed is right, and the figures that say so, for the check line."""
    from wlplan.models.simulator import DEFAULT_PARAMS

    mtw = rows[:, 1:]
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
