"""Where a plan's predicted loads part from the executed ones: ψ's error or Φ's rollout.

    python examples/plan_replay.py out/study/seed-7/N15/tree-d11/results.json [...]
    python examples/plan_replay.py RESULTS.json --weights W4   # another trained model

Replays each plan's cycles (its dig poses and actions, as recorded) in the reference
simulator from the plan's initial pile and, before each loading, asks the world model
for its load mass twice with the plan's action: on the simulator's pile (the pile the
loading really meets) and on Φ's rolled-out pile (the pile an open-loop plan expects:
the model's own expansion of every earlier cycle). Per cycle it prints the executed
mass with the event that ended the dig (curl, stall, time) and its duration, ψ's mass
on each pile and the soil volume of both piles. Where ψ on the
simulator's pile is as far from the executed mass as the plan's prediction, the error
is ψ's own; where only ψ on Φ's pile is off, it is the rollout's. ``--weights DIR``
puts another trained model (``wlplan train --out DIR``) in the shipped one's place.
Check: the replayed masses equal the recorded executed ones (exit 1 otherwise).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

LAST = 5  # cycles printed per plan, from the end (all with --all)


def replay(record: dict, model) -> list[dict]:
    """One row per cycle: executed mass (kg), the event that ended the dig and its
    duration (s), ψ's mass on the simulator's pile and on Φ's (kg), the plan's recorded
    prediction (kg) and both piles' soil volume (m³)."""
    from wlplan.models.pile import reference_pile
    from wlplan.models.simulator import simulate

    pile = record["scenario"]["pile"]
    if pile.get("seed") is None:
        raise ValueError(f"{record['pile']}: replays only piles given by seed")
    real = expected = reference_pile(int(pile["seed"]))
    rows = []
    for c in record["cycles"]:
        p = c["dig_pose"]
        pose = np.array([p["x_m"], p["y_m"], math.radians(p["theta_deg"])])
        a = np.asarray(c["a_load"], dtype=float)
        masses = model.predict_loads([real, expected], np.stack([pose, pose]),
                                     np.stack([a, a])).mass
        done = simulate(real, pose, a)
        rows.append({"cycle": c["cycle"], "executed": done.mass, "event": done.event,
                     "dig_s": done.time,
                     "recorded": c["executed"]["load"]["M_kg"],
                     "psi_on_sim": float(masses[0]), "psi_on_phi": float(masses[1]),
                     "planned": c["predicted"]["load"]["M_kg"],
                     "volume_sim": real.volume(), "volume_phi": expected.volume()})
        expected = model.expand([expected], pose[None], a[None])[0]
        real = done.heightfield
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", nargs="+", type=Path, help="results.json of a search")
    ap.add_argument("--weights", type=Path, help="a trained model's folder (default: shipped)")
    ap.add_argument("--all", action="store_true", help=f"every cycle, not the last {LAST}")
    args = ap.parse_args(argv)
    import torch
    from wlplan.models.errors import InputError
    from wlplan.models.neural import NeuralWorldModel

    torch.set_num_threads(1)
    records = []
    try:  # every input read before anything is printed
        model = NeuralWorldModel.load(args.weights)
        for path in args.results:
            try:
                record = json.loads(path.read_text())
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}: not JSON ({e})") from None
            if not isinstance(record, dict) or "cycles" not in record:
                raise ValueError(f"{path}: not a search's results.json")
            records.append((path, record))
    except (OSError, ValueError, KeyError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"model {model.identity}")
    ok = True
    for path, record in records:
        try:
            rows = replay(record, model)
        except (ValueError, KeyError) as e:
            print(f"error: {path}: {e}", file=sys.stderr)
            return 2
        print(f"{path}: cycle, executed, ψ on the simulator's pile, ψ on Φ's pile "
              "(the plan's prediction), soil volume of both piles")
        for r in rows if args.all else rows[-LAST:]:
            print(f"  {r['cycle']:3d}  executed {r['executed'] / 1000:5.2f} t ({r['event']} "
                  f"after {r['dig_s']:4.1f} s)  ψ on the "
                  f"simulator's pile {r['psi_on_sim'] / 1000:5.2f} t  ψ on Φ's "
                  f"{r['psi_on_phi'] / 1000:5.2f} t (planned {r['planned'] / 1000:5.2f})  "
                  f"volume {r['volume_sim']:7.2f} / {r['volume_phi']:7.2f} m³")
        sim, phi = (np.mean([abs(r[k] - r["executed"]) for r in rows]) / 1000
                    for k in ("psi_on_sim", "psi_on_phi"))
        print(f"  mean |error| over the plan: ψ on the simulator's pile {sim:.2f} t, "
              f"on Φ's {phi:.2f} t")
        ok &= all(abs(r["executed"] - r["recorded"]) <= 1e-6 * max(r["recorded"], 1.0)
                  for r in rows)
    print(f"check: the replayed masses equal the recorded executed ones: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
