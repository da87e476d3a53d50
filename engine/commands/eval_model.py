"""``wlplan eval-model``: the neural world model's accuracy on fresh simulator loadings.

Fresh means piles never used in training: pile seeds ``1_000_000 + 1000·S + k``
for ``--seed S`` (training uses seeds from 100 up, 0–99 are kept for
evaluation). The fresh loadings are drawn as the training data are: poses on
fresh and dug faces, each loaded with several actions (models.dataset). Four
checks, as in docs/world-model.md: ψ and Φ accuracy; ψ's sense of the action
(rank correlation across the actions of one pose); the optimal action of
Eq. (10), executed in the simulator, against the initial guess and against the
simulator's own ceiling (the best of 40 executed actions around it); and an
open-loop Φ rollout beside the simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

EVAL_PILE_BASE = 1_000_000
CEILING_SAMPLES = 40  # executed actions per pose for the simulator's own ceiling
CEILING_RADIUS = 0.3  # a-units: they are uniform in a₀ ± this, clipped to [0, 1]⁴


def register(sub) -> None:
    p = sub.add_parser("eval-model", help="accuracy of the world model on fresh loadings")
    p.add_argument("--samples", type=int, default=200, help="fresh random loadings")
    p.add_argument("--seed", type=int, default=0, help="seeds the fresh piles and actions")
    p.add_argument("--per-pile", type=int, default=10,
                   help="samples per fresh pile (poses × actions, as the training data)")
    p.add_argument("--rollout", type=int, default=15, metavar="STEPS",
                   help="open-loop Φ rollout length from a fresh pile (0: none)")
    p.add_argument("--weights", type=Path, default=None, help="weights folder (default: shipped)")
    p.add_argument("--test-data", type=Path, default=None, metavar="DATA.zarr",
                   help="also the accuracy on the held-out test piles of this dataset "
                        "(the split the weights' world_model.json records)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys
    from functools import partial

    from tqdm import tqdm
    from wlplan.models.errors import InputError
    from wlplan.models.neural import NeuralWorldModel

    for name, value, low in (("--samples", args.samples, 1), ("--per-pile", args.per_pile, 1),
                             ("--rollout", args.rollout, 0), ("--seed", args.seed, 0)):
        if value < low:
            raise InputError(f"{name} must be >= {low}, got {value}")
    if -(-args.samples // args.per_pile) > 999:
        # fresh pile seeds are BASE + 1000·seed + k, and k = 999 is the rollout's pile
        raise InputError(f"--samples / --per-pile may need at most 999 fresh piles, got "
                         f"{-(-args.samples // args.per_pile)}; raise --per-pile")
    model = NeuralWorldModel.load(args.weights)
    test = _test_split(args.test_data, args.weights) if args.test_data else None
    bar = partial(tqdm, disable=args.quiet, file=sys.stderr, leave=False)
    samples, states = _fresh(args.samples, args.seed, args.per_pile, bar=bar)
    out = {"weights": model.identity, "seed": args.seed, "samples": args.samples,
           "accuracy": _accuracy(model, samples),
           "optimal_action": _action_check(model, states, seed=args.seed, bar=bar)}
    if test is not None:
        out["test_accuracy"] = _accuracy(model, test)
    if args.rollout:
        out["rollout"] = rollout(model, EVAL_PILE_BASE + 1000 * args.seed + 999,
                                 steps=args.rollout, rng_seed=args.seed, bar=bar)
    if args.json:
        print(json.dumps(_nan_to_none(out), allow_nan=False))
    else:
        _print(out)
    return 0


def _nan_to_none(v):
    """``v`` with every NaN float as None: a mean over nothing (no changed cell in a tiny
    sample) is NaN, which is not JSON."""
    if isinstance(v, dict):
        return {k: _nan_to_none(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_nan_to_none(x) for x in v]
    return None if isinstance(v, float) and v != v else v


def _fresh(n: int, seed: int, per_pile: int, *, bar=None):
    """Sample arrays (dataset FIELDS) of n fresh loadings and the (pile, pose) of each pose.

    Drawn as the training data are (models.dataset.random_poses): per pile a chain,
    poses on its fresh and dug faces, several actions per pose. ``bar``: a tqdm-like
    wrapper for the loop over piles (progress), or None."""
    import numpy as np
    from wlplan.models.dataset import ACTIONS_PER_POSE, CHAIN, FIELDS, random_poses, samples_of

    parts, states = [], []
    piles = range(-(-n // per_pile))
    for e in (piles if bar is None else bar(piles, desc="fresh loadings", unit="pile")):
        k = min(per_pile, n - e * per_pile)
        pile = EVAL_PILE_BASE + 1000 * seed + e
        rows = list(random_poses(pile, rng_seed=seed, chain=CHAIN,
                                 poses=-(-k // ACTIONS_PER_POSE), actions=ACTIONS_PER_POSE))
        parts.append({key: v[:k] for key, v in samples_of(pile, rows).items()})
        states += [(hf, pose) for _, hf, pose, _, _ in rows][: -(-k // ACTIONS_PER_POSE)]
    return {k: np.concatenate([p[k] for p in parts]).astype(FIELDS[k][1]) for k in FIELDS}, states


def _test_split(data: Path, weights) -> dict:
    """Samples of data on the test piles recorded in the weights' training report."""
    import numpy as np
    from wlplan.models.dataset import load
    from wlplan.models.errors import InputError
    from wlplan.models.neural import WEIGHTS_DIR
    from wlplan.models.training import CONFIG_FILE, read_config

    folder = Path(weights or WEIGHTS_DIR)
    cfg = read_config(folder)
    try:
        piles = [int(p) for p in cfg["report"]["piles"]["test"]]
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{folder / CONFIG_FILE} records no test split") from None
    d = load(data)
    keep = np.isin(d["pile"], piles)
    if not keep.any():
        raise InputError(f"{data} holds none of the weights' {len(piles)} test piles")
    return {k: v[keep] for k, v in d.items()}


def _accuracy(model, samples) -> dict:
    from wlplan.models.training import accuracy

    return accuracy(model.phi, model.psi, samples)


def _action_check(model, states, *, seed: int, bar=None) -> dict:
    """Executed wᵀP_load of the optimised action vs the initial guess, same (pile, pose),
    and the simulator's own ceiling there: the best of CEILING_SAMPLES executed actions
    uniform in a₀ ± CEILING_RADIUS (as examples/action_headroom.py draws them)."""
    import numpy as np
    from wlplan.models.scenario import load_cost
    from wlplan.models.simulator import A_LOAD_INITIAL, simulate

    piles, poses = [s[0] for s in states], np.array([s[1] for s in states])
    plan = model.plan_loads(piles, poses)
    a0 = np.asarray(A_LOAD_INITIAL, dtype=float)
    rng = np.random.default_rng([seed, 7])
    opt, init, best, pred_err = [], [], [], []
    rows = zip(piles, poses, plan.a_load, plan.mass, strict=True)
    if bar is not None:  # 42 simulated loadings per pose: most of the command's time
        rows = bar(rows, total=len(piles), desc="action check", unit="pose")
    for hf, pose, a, m in rows:
        r_opt, r_init = simulate(hf, pose, a), simulate(hf, pose, a0)
        opt.append(float(load_cost(r_opt.mass, r_opt.time, r_opt.work)))
        init.append(float(load_cost(r_init.mass, r_init.time, r_init.work)))
        pred_err.append(abs(m - r_opt.mass) / max(r_opt.mass, 1.0))
        box = np.clip(a0 + rng.uniform(-CEILING_RADIUS, CEILING_RADIUS,
                                       (CEILING_SAMPLES, 4)), 0.0, 1.0)
        best.append(min(float(load_cost(r.mass, r.time, r.work))
                        for r in (simulate(hf, pose, b) for b in box)))
    opt, init, best = np.array(opt), np.array(init), np.array(best)
    return {"n": len(opt), "beats_initial": float(np.mean(opt < init)),
            "ceiling_beats_initial": float(np.mean(best < init)),
            "not_worse": float(np.mean(opt <= init + 1e-9)),
            "mean_gain": float(np.mean((init - opt) / init)),
            "ceiling_mean_gain": float(np.mean((init - np.minimum(best, init)) / init)),
            "mean_cost_optimal": float(opt.mean()), "mean_cost_initial": float(init.mean()),
            "mean_cost_ceiling": float(best.mean()),
            "predicted_cost_optimal": float(plan.cost().mean()),
            "mass_rel_error_at_optimum": float(np.mean(pred_err))}


def rollout(model, pile_seed: int, *, steps: int, rng_seed: int, bar=None) -> dict:
    """Open-loop Φ from a fresh pile beside the simulator, same poses and actions per step.

    Poses are drawn from ``listup`` of the simulator's pile (where a planner that
    re-observes would dig), actions uniform on [0,1]^4. Per step: mean |ΔH| between
    the two piles over the cells either has changed (cm), the soil each has removed
    in total (m³), and the model pile's steepest slope above tan(repose).
    """
    import math

    import numpy as np
    from wlplan.models.listup import listup
    from wlplan.models.machine import REPOSE_ANGLE_DEG
    from wlplan.models.pile import reference_pile
    from wlplan.models.repose import max_slope
    from wlplan.models.simulator import simulate

    rng = np.random.default_rng([rng_seed, pile_seed])
    h0 = reference_pile(pile_seed)
    sim = mod = h0
    tan = math.tan(math.radians(REPOSE_ANGLE_DEG))
    rows = []
    for _ in (range(steps) if bar is None else bar(range(steps), desc="rollout", unit="step")):
        poses = listup(sim)
        pose = poses[rng.integers(len(poses))]
        a = rng.uniform(0.0, 1.0, 4)
        sim = simulate(sim, pose, a).heightfield
        mod = model.expand([mod], pose[None], a[None])[0]
        changed = (np.abs(sim.z - h0.z) > 0.01) | (np.abs(mod.z - h0.z) > 0.01)
        rows.append({
            "mae_cm": float(np.abs(sim.z - mod.z)[changed].mean() * 100) if changed.any() else 0.0,
            "removed_sim_m3": h0.volume() - sim.volume(),
            "removed_model_m3": h0.volume() - mod.volume(),
            "slope_excess": float(max_slope(mod.z, cell=mod.cell).max() - tan),
        })
    return {"pile_seed": pile_seed, "steps": rows,
            "max_slope_excess": max(r["slope_excess"] for r in rows)}


def _print(out: dict) -> None:
    act = out["optimal_action"]
    print(f"world model {out['weights']}")
    for key, what in (("test_accuracy", "held-out test loadings"),
                      ("accuracy", f"fresh loadings (seed {out['seed']})")):
        if key in out:
            _print_accuracy(out[key], what)
    print(f"optimal action       beats [1, 0, 0.5, 0.5] in the simulator on "
          f"{act['beats_initial']:.0%} of {act['n']} poses, mean gain "
          f"{act['mean_gain']:+.2%} (w'P {act['mean_cost_optimal']:.3f} vs "
          f"{act['mean_cost_initial']:.3f})")
    print(f"  simulator ceiling  the best of {CEILING_SAMPLES} executed actions in "
          f"a0 ± {CEILING_RADIUS} beats it on {act['ceiling_beats_initial']:.0%}, mean gain "
          f"{act['ceiling_mean_gain']:+.2%}")
    if "rollout" in out:
        ro = out["rollout"]
        print(f"rollout (pile {ro['pile_seed']}): step  MAE cm  removed sim/model m3  slope excess")
        for i, r in enumerate(ro["steps"], 1):
            print(f"  {i:4d}  {r['mae_cm']:6.2f}  {r['removed_sim_m3']:7.2f} / "
                  f"{r['removed_model_m3']:7.2f}  {r['slope_excess']:+.3f}")


def _print_accuracy(acc: dict, what: str) -> None:
    e = acc["psi_rel_error"]
    print(f"on {acc['n']} {what}:")
    print(f"  psi relative error   M {e['M']:.2%}   T {e['T']:.2%}   W {e['W']:.2%}")
    print(f"  phi relative error   window volume {acc['phi_rel_error_window_volume']:.2%}   "
          f"removed volume {acc['phi_rel_error_removed_volume']:.2%} "
          f"(phi alone, before the mass balance: {acc['phi_raw_rel_error_removed_volume']:.2%}; "
          f"the balance with the executed M: "
          f"{acc['phi_balance_ceiling_rel_error_removed_volume']:.2%})")
    rank = acc["psi_action_rank"]
    print(f"  psi action sense     rank correlation with the executed w'P across the "
          f"actions of a pose {rank['mean']:.2f} (mean of {rank['poses']} poses)")
    print(f"  phi height change    cell MAE {acc['phi_cell_mae_m'] * 100:.2f} cm "
          f"({acc['phi_cell_mae_changed_m'] * 100:.2f} cm on changed cells; "
          f"mean |change| {acc['phi_cell_mean_abs_change_m'] * 100:.2f} cm)")
