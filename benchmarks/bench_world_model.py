"""World-model speed on one core: ψ + optimal action per candidate, and Φ per expansion.

    python benchmarks/bench_world_model.py [--repeats R] [--weights DIR] [--compare DIR] [--tiny]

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
import statistics
import time

import numpy as np
from _machine import machine_line


def _candidates(n: int, piles, rng) -> tuple[list, np.ndarray]:
    from wlplan.models.listup import listup

    cands = [(hf, p) for hf in piles for p in listup(hf)]
    idx = np.arange(n) % len(cands)
    poses = np.array([cands[i][1] for i in idx], dtype=np.float64)
    poses[:, :2] += rng.uniform(-0.05, 0.05, (n, 2))
    return [cands[i][0] for i in idx], poses


def _time(fns, repeats: int) -> list[float]:
    """Median seconds of each ``fn()`` in ``fns`` over ``repeats`` rounds after one warm-up;
    the functions take turns within each round, so a change in the machine's load falls
    on all of them alike."""
    for fn in fns:
        fn()
    ts = [[] for _ in fns]
    for _ in range(repeats):
        for t, fn in zip(ts, fns, strict=True):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return [statistics.median(t) for t in ts]


def _timings(models, piles, sizes, n1: int, repeats: int) -> dict[str, tuple[int, list]]:
    """{what: (candidates, [ms per candidate of each model])} on the same candidates."""
    rng = np.random.default_rng(0)
    out = {}
    for n in sizes:
        hs, poses = _candidates(n, piles, rng)
        ts = _time([lambda m=m, h=hs, p=poses: m.plan_loads(h, p) for m in models], repeats)
        out[f"psi + optimal action, batched {n}"] = (n, [t / n * 1e3 for t in ts])
    hs, poses = _candidates(n1, piles, rng)
    a = rng.uniform(0, 1, (n1, 4))

    def one_at_a_time(m):
        for h, p in zip(hs, poses, strict=True):
            m.plan_loads([h], p[None])

    def expand_one(m):
        for h, p, a_ in zip(hs, poses, a, strict=True):
            m.expand([h], p[None], a_[None])

    for what, fn in (("psi + optimal action, one at a time", one_at_a_time),
                     ("phi expansion (with replace + repose)", expand_one),
                     ("phi expansion, batched", lambda m: m.expand(hs, poses, a))):
        ts = _time([lambda m=m, fn=fn: fn(m) for m in models], repeats)
        out[what] = (n1, [t / n1 * 1e3 for t in ts])
    return out


def _weights_of(where: str) -> str:
    """A weights folder: ``where`` itself, or models/weights/ of git revision ``where``
    written to a temporary folder."""
    import subprocess
    import tempfile

    if os.path.isdir(where):
        return where
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tempfile.mkdtemp(prefix="wlplan-weights-")
    try:
        tree = ["git", "-C", root, "ls-tree", "--name-only", f"{where}:models/weights"]
        names = subprocess.run(tree, capture_output=True, text=True, check=True).stdout.split()
        for name in names:
            blob = subprocess.run(["git", "-C", root, "show", f"{where}:models/weights/{name}"],
                                  capture_output=True, check=True).stdout
            with open(os.path.join(out, name), "wb") as f:
                f.write(blob)
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit(f"--compare {where}: neither a folder nor a git revision with "
                         f"models/weights/ ({exc})") from None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--weights", default=None, help="weights folder (default: shipped)")
    ap.add_argument("--compare", default=None, metavar="DIR|REV",
                    help="a second model timed on the same candidates in this run: a weights "
                         "folder, or a git revision whose models/weights/ is used")
    ap.add_argument("--tiny", action="store_true", help="smoke-test budget (one repeat, small)")
    args = ap.parse_args(argv)

    import torch
    from wlplan.models.neural import NeuralWorldModel
    from wlplan.models.pile import reference_pile

    torch.set_num_threads(1)  # one core, as the paper's per-candidate figures
    repeats = 1 if args.tiny else args.repeats
    sizes = (8,) if args.tiny else (64, 256)
    n1 = 4 if args.tiny else 32
    model = NeuralWorldModel.load(args.weights)
    other = NeuralWorldModel.load(_weights_of(args.compare)) if args.compare else None
    piles = [reference_pile(s) for s in range(1 if args.tiny else 4)]
    print(machine_line(f"torch {torch.__version__}, 1 thread; model {model.identity}"
                       + (f", compared with {other.identity}" if other else "")))
    rows = _timings([model] + ([other] if other else []), piles, sizes, n1, repeats)
    head = "what                                    candidates   ms/candidate"
    print(head + (f"   {other.identity} ms   ratio" if other else ""))
    for what, (n, ms) in rows.items():
        row = f"{what:<40s}{n:10d}   {ms[0]:12.3f}"
        if other:
            row += f"   {ms[1]:{len(other.identity) + 3}.3f}   {ms[0] / ms[1]:5.2f}"
        print(row)
    if other:
        worst = max(ms[0] / ms[1] for _, ms in rows.values())
        print(f"goal: per candidate no slower than {other.identity} (ratio <= 1.00); "
              f"worst ratio {worst:.2f} (a speed goal, printed, not enforced; the two models "
              "take turns in each timing round)")
    # What is timed must also be right: batched and one at a time give the same answers
    # (float32 rows differ in the last bits with the batch they are computed in).
    rng = np.random.default_rng(1)
    hs, poses = _candidates(n1, piles, rng)
    a = rng.uniform(0, 1, (n1, 4))
    if other:  # an expansion's repose cost follows the area it changes
        area = [np.mean([np.count_nonzero(np.abs(k.z - h.z) > 0.01) * h.cell ** 2
                         for k, h in zip(m.expand(hs, poses, a), hs, strict=True)])
                for m in (model, other)]
        print(f"area an expansion changes by more than 1 cm, mean over {n1} candidates: "
              f"{area[0]:.2f} m² against {other.identity}'s {area[1]:.2f} m²")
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
    err, guess = _psi_mass_error(model)
    ok_psi = err <= PSI_MASS_SHARE * guess  # NaN fails too
    print(f"check: psi's M against the simulator's on {FIDELITY_LOADINGS} held-out loadings "
          f"(mean |error| / mean M {err:.3f}, must be <= {PSI_MASS_SHARE} x {guess:.3f}, the "
          f"error of their own mean mass as a constant guess): {ok_psi}")
    return 0 if ok_plan and ok_phi and ok_psi else 1


# The check above holds for any weights, wrong ones too; this one asks whether ψ knows
# the loads it is timed on: its mass error must be at most half that of the loadings'
# own mean mass used as a constant guess (an oracle constant, so a ψ that predicts
# one typical load fails). On these 16 loadings the shipped weights give 3.1 %, the
# constant guess 14.5 %, the sim-1 world model's weights (neural-31f7988633310693) 25 %.
PSI_MASS_SHARE = 0.5
FIDELITY_LOADINGS = 16


def _psi_mass_error(model) -> tuple[float, float]:
    """ψ's mass error on loadings simulated here, as tests/models/test_neural.py's accuracy
    floor computes it: mean |M_ψ - M_sim| / mean M_sim, and the same error of the
    loadings' mean mass as a constant prediction. The loadings are the data set's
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
    guess = np.full_like(executed, executed.mean())
    return float(relative_error(predicted, executed)), float(relative_error(guess, executed))


if __name__ == "__main__":
    raise SystemExit(main())
