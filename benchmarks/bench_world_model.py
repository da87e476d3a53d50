"""World-model speed on one core: ψ + optimal action per candidate, and Φ per expansion.

    python benchmarks/bench_world_model.py [--repeats R] [--weights DIR] [--tiny]

Candidates are distinct (pile, pose) pairs — listup poses of four reference
piles, each jittered so no two share a window — so the per-pose work (cutout,
encoder, descent) is all counted. The paper's figures: ~45 ms per candidate for
ψ + optimal action, 2.5 ms per Φ expansion; the goal here is ≤ 0.5 ms per
candidate batched. What is timed is also checked (exit 1 if not): batched equals
one at a time, and ψ's loaded mass is close to the simulator's.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np


def _candidates(n: int, piles, rng) -> tuple[list, np.ndarray]:
    from wlplan.models.listup import listup

    cands = [(hf, p) for hf in piles for p in listup(hf)]
    idx = np.arange(n) % len(cands)
    poses = np.array([cands[i][1] for i in idx], dtype=np.float64)
    poses[:, :2] += rng.uniform(-0.05, 0.05, (n, 2))
    return [cands[i][0] for i in idx], poses


def _time(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` runs after one warm-up."""
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--weights", default=None, help="weights folder (default: shipped)")
    ap.add_argument("--tiny", action="store_true", help="smoke-test budget (one repeat, small)")
    args = ap.parse_args(argv)

    import torch
    from wlplan.models.neural import NeuralWorldModel
    from wlplan.models.pile import reference_pile

    torch.set_num_threads(1)  # one core, as the paper's per-candidate figures
    repeats = 1 if args.tiny else args.repeats
    sizes = (8,) if args.tiny else (64, 256)
    model = NeuralWorldModel.load(args.weights)
    rng = np.random.default_rng(0)
    piles = [reference_pile(s) for s in range(1 if args.tiny else 4)]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, 1 thread; model {model.identity}")
    print("what                                    candidates   ms/candidate")
    for n in sizes:
        hs, poses = _candidates(n, piles, rng)
        t = _time(lambda hs=hs, poses=poses: model.plan_loads(hs, poses), repeats)
        print(f"psi + optimal action, batched           {n:10d}   {t / n * 1e3:12.3f}")
    n1 = 4 if args.tiny else 32
    hs, poses = _candidates(n1, piles, rng)

    def one_at_a_time():
        for h, p in zip(hs, poses, strict=True):
            model.plan_loads([h], p[None])

    t = _time(one_at_a_time, repeats)
    print(f"psi + optimal action, one at a time     {n1:10d}   {t / n1 * 1e3:12.3f}")
    a = rng.uniform(0, 1, (n1, 4))

    def expand_one():
        for h, p, a_ in zip(hs, poses, a, strict=True):
            model.expand([h], p[None], a_[None])

    t = _time(expand_one, repeats)
    print(f"phi expansion (with replace + repose)   {n1:10d}   {t / n1 * 1e3:12.3f}")
    t = _time(lambda: model.expand(hs, poses, a), repeats)
    print(f"phi expansion, batched                  {n1:10d}   {t / n1 * 1e3:12.3f}")
    # What is timed must also be right: batched and one at a time give the same answers
    # (float32 rows differ in the last bits with the batch they are computed in).
    batched = model.plan_loads(hs, poses)
    single = [model.plan_loads([h], p[None]) for h, p in zip(hs, poses, strict=True)]
    ok_plan = (np.allclose(batched.a_load, np.vstack([s.a_load for s in single]), atol=1e-5)
               and np.allclose(batched.cost(), np.concatenate([s.cost() for s in single]),
                               rtol=1e-5))
    kids = model.expand(hs, poses, a)
    ok_phi = all(np.allclose(k.z, model.expand([h], p[None], a_[None])[0].z, atol=1e-5)
                 for k, h, p, a_ in zip(kids, hs, poses, a, strict=True))
    print(f"check: batched == one at a time (actions, costs to 1e-5): {ok_plan}; "
          f"phi batched == one at a time (heights to 1e-5 m): {ok_phi}")
    err = _psi_mass_error(model)
    ok_psi = err <= PSI_MASS_BOUND  # NaN fails too
    print(f"check: psi's M against the simulator's on {FIDELITY_LOADINGS} held-out loadings "
          f"(mean |error| / mean M {err:.3f}, must be <= {PSI_MASS_BOUND}): {ok_psi}")
    return 0 if ok_plan and ok_phi and ok_psi else 1


# The check above holds for any weights, wrong ones too; this one asks whether ψ knows
# the loads it is timed on. Measured on these 8 loadings: shipped weights 1.4 % (1.6 % on
# the card's test set); ψ with freshly initialised weights 13 %; the loadings' own mean
# mass as a constant guess 10.5 % (random actions mostly fill the bucket, so M varies
# little and the bound must sit well under that).
PSI_MASS_BOUND = 0.05
FIDELITY_LOADINGS = 8


def _psi_mass_error(model) -> float:
    """ψ's mass error on loadings simulated here, as tests/models/test_neural.py's accuracy
    floor computes it: mean |M_ψ - M_sim| / mean M_sim. The loadings are the data set's
    own (models.dataset.random_loadings: chained, jittered listup poses, uniform random
    actions) on piles 2,000,000 and 2,000,001, which no training run uses."""
    from wlplan.models.dataset import random_loadings
    from wlplan.models.training import relative_error

    per_pile = FIDELITY_LOADINGS // 2
    rows = [x for k in range(2) for x in random_loadings(2_000_000 + k, rng_seed=7, n=per_pile)]
    piles = [hf for hf, _, _, _ in rows]
    poses = np.array([pose for _, pose, _, _ in rows])
    actions = np.array([a for _, _, a, _ in rows])
    executed = np.array([r.mass for _, _, _, r in rows])
    predicted = model.predict_loads(piles, poses, actions).mass
    return float(relative_error(predicted, executed))


if __name__ == "__main__":
    raise SystemExit(main())
