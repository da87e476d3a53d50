"""How often can *any* smooth local model beat the initial loading action? (issue 4)

The optimised action is asked to beat the initial guess a₀ = [1, 0, 0.5, 0.5],
executed in the simulator, on ≥ 80 % of held-out poses. This script asks how far
that is possible at all in the reference simulator, independent of ψ: per pose it
executes ``--samples`` actions drawn uniformly from the box a₀ ± R (clipped to
[0, 1]⁴), fits the executed wᵀP_load by least squares, and executes what the fit
recommends:

* *linear*: a step of length s (a-units) down the fitted gradient;
* *quadratic*: the fitted quadratic's minimum inside the box.

A fit on many executed samples is the best local information any learned model
could have about that pose, so its win rate is a ceiling for a descent through
a model of the simulator. The poses are those of
``wlplan eval-model --samples N --seed S`` (same piles, same poses).

    python examples/action_headroom.py --poses 300 --seed 0 --samples 40

Output: a table on stdout, and with ``--json F`` the numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RADII = (0.05, 0.1, 0.3)  # a-units, half-width of the sampled box around a₀
STEPS = (0.05, 0.1, 0.2)  # a-units, step down the fitted linear gradient


def _quadratic_features(d: np.ndarray) -> np.ndarray:
    """[K, 15] features 1, d, d_i d_j (i ≤ j) of offsets d [K, 4] from a₀."""
    quad = [d[:, i] * d[:, j] for i in range(4) for j in range(i, 4)]
    return np.column_stack([np.ones(len(d)), d, *quad])


def _pose(job: tuple) -> dict:
    """Executed costs for one (pile, pose): a₀, each fit's recommendation, per radius."""
    from scipy.optimize import minimize
    from wlplan.models.scenario import load_cost
    from wlplan.models.simulator import A_LOAD_INITIAL, simulate

    i, hf, pose, n_samples, seed = job
    a0 = np.asarray(A_LOAD_INITIAL, dtype=float)

    def cost(a) -> float:
        r = simulate(hf, pose, np.asarray(a, dtype=float))
        return float(load_cost(r.mass, r.time, r.work))

    rng = np.random.default_rng([seed, i])
    out = {"initial": cost(a0)}
    for radius in RADII:
        lo, hi = np.maximum(a0 - radius, 0.0), np.minimum(a0 + radius, 1.0)
        a = rng.uniform(lo, hi, (n_samples, 4))
        y = np.array([cost(x) for x in a])
        d = np.vstack([np.zeros(4), a - a0])
        f = np.concatenate([[out["initial"]], y])
        lin, *_ = np.linalg.lstsq(np.column_stack([np.ones(len(d)), d]), f, rcond=None)
        g = lin[1:] / (np.linalg.norm(lin[1:]) + 1e-12)
        for s in STEPS:
            out[f"linear R={radius} s={s}"] = cost(np.clip(a0 - s * g, 0.0, 1.0))
        quad, *_ = np.linalg.lstsq(_quadratic_features(d), f, rcond=None)

        def model(x, quad=quad):
            return float(_quadratic_features((x - a0)[None])[0] @ quad)

        starts = [a0, *a[np.argsort(y)[:4]]]
        best = min((minimize(model, x0, method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)))
                    for x0 in starts), key=lambda r: r.fun)
        out[f"quadratic R={radius}"] = cost(best.x)
        out[f"best sample R={radius}"] = float(y.min())
    return out


def main(argv=None) -> int:
    from tqdm import tqdm
    from wlplan.engine.commands.eval_model import _fresh

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--poses", type=int, default=300)
    p.add_argument("--seed", type=int, default=0, help="eval-model's seed: which fresh poses")
    p.add_argument("--samples", type=int, default=40, help="executed actions per pose and radius")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    from wlplan.models.dataset import ACTIONS_PER_POSE

    # eval-model's fresh samples come as poses × actions: the same poses
    _, states = _fresh(args.poses * ACTIONS_PER_POSE, args.seed, 10)
    jobs = [(i, hf, pose, args.samples, args.seed) for i, (hf, pose) in enumerate(states)]
    with ProcessPoolExecutor(args.workers) as ex:
        rows = list(tqdm(ex.map(_pose, jobs), total=len(jobs), desc="poses", file=sys.stderr))
    init = np.array([r["initial"] for r in rows])
    summary = {}
    print(f"{len(rows)} poses (eval-model seed {args.seed}), {args.samples} executed samples "
          "per pose and radius")
    print(f"{'recommendation':32s} {'beats a0':>9s} {'mean gain':>10s}")
    for key in rows[0]:
        if key == "initial":
            continue
        v = np.array([r[key] for r in rows])
        beats, gain = float(np.mean(v < init)), float(np.mean((init - v) / init))
        summary[key] = {"beats_initial": beats, "mean_relative_gain": gain}
        print(f"{key:32s} {beats:9.0%} {gain:10.2%}")
    if args.json:
        args.json.write_text(json.dumps({"poses": len(rows), "seed": args.seed,
                                         "samples": args.samples, "results": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
