"""Open-loop Φ rollouts with and without the Φ–ψ mass balance (docs/world-model.md).

    python examples/rollout_balance.py [--piles 4] [--steps 15]

On fresh piles 1,000,900, 1,000,901, ... (nobody trains on them) the shipped
model is rolled out open loop beside the simulator (eval-model's rollout:
poses from listup of the simulator's pile, uniform actions), once as shipped
and once with the mass balance switched off, and the cumulative removed soil
of the two is compared with the simulator's.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def run(model, piles: int, steps: int) -> list[float]:
    from wlplan.engine.commands.eval_model import rollout

    errs = []
    for k in range(piles):
        last = rollout(model, 1_000_900 + k, steps=steps, rng_seed=k)["steps"][-1]
        errs.append((last["removed_model_m3"] - last["removed_sim_m3"]) / last["removed_sim_m3"])
    return errs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--piles", type=int, default=4)
    ap.add_argument("--steps", type=int, default=15)
    args = ap.parse_args(argv)
    import wlplan.models.neural as neural

    model = neural.NeuralWorldModel.load()
    shipped = run(model, args.piles, args.steps)
    balance = neural.balance_removal
    neural.balance_removal = lambda h, new, removed, cell: new  # φ alone
    try:
        raw = run(model, args.piles, args.steps)
    finally:
        neural.balance_removal = balance
    print(f"model {model.identity}; {args.piles} fresh piles, {args.steps} open-loop loadings")
    for name, e in (("with the mass balance", shipped), ("phi alone", raw)):
        print(f"{name:22s} cumulative removed soil vs the simulator: "
              f"{', '.join(f'{v:+.1%}' for v in e)}; mean |error| {np.mean(np.abs(e)):.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
