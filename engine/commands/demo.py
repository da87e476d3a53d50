"""``wlplan demo``: the reference scenario as far as the engine goes today.

Pile 0 of the reference scenario: its listup candidates, one loading with the
paper's initial action a_load = [1, 0, 0.5, 0.5] at each, executed in the
reference simulator, and the pile rendered with its candidates.
"""

from __future__ import annotations

import json
import math
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the reference scenario (pile 0) and print a table")
    p.add_argument("--seed", type=int, default=0, help="reference pile seed")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="folder for results")
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from engine.plots import plot_pile
    from models.listup import listup
    from models.pile import reference_pile
    from models.scenario import DIG_REGION, RECEIVER_POSE, load_cost
    from models.simulator import A_LOAD_INITIAL, simulate

    hf = reference_pile(args.seed)
    cands = listup(hf)
    rows = []
    for i, pose in enumerate(tqdm(cands, desc="loadings", unit="dig", leave=False)):
        r = simulate(hf, pose, A_LOAD_INITIAL)
        rows.append({
            "candidate": i, "x_m": pose[0], "y_m": pose[1], "theta_deg": math.degrees(pose[2]),
            "mass_kg": r.mass, "time_s": r.time, "work_J": r.work,
            "load_cost": float(load_cost(r.mass, r.time, r.work)), "balance_m3": r.balance,
        })
    best = min(rows, key=lambda r: r["load_cost"])
    print(f"reference pile {args.seed}: {hf.volume():.1f} m3, {len(cands)} listup candidates, "
          f"a_load = {list(A_LOAD_INITIAL)}")
    print(f"{'#':>3} {'x [m]':>7} {'y [m]':>6} {'θ [deg]':>8} {'M [t]':>6} {'T [s]':>6} "
          f"{'W [MJ]':>7} {'wᵀP_load':>9}")
    for r in rows:
        mark = " *" if r is best else ""
        print(f"{r['candidate']:>3} {r['x_m']:7.2f} {r['y_m']:6.2f} {r['theta_deg']:8.1f} "
              f"{r['mass_kg'] / 1e3:6.2f} {r['time_s']:6.2f} {r['work_J'] / 1e6:7.3f} "
              f"{r['load_cost']:9.3f}{mark}")
    print("* best candidate by loading cost (paper WA320-7: ≈ 4.3 t, 13 s, 0.41 MJ per loading)")
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = args.out / "loadings.json.tmp"
    tmp.write_text(json.dumps({"seed": args.seed, "a_load": list(A_LOAD_INITIAL),
                               "loadings": rows}, indent=1))
    tmp.replace(args.out / "loadings.json")
    plot_pile(hf, args.out / "pile.png", region=DIG_REGION, receiver=RECEIVER_POSE,
              candidates=cands, title=f"reference pile {args.seed}")
    print(f"wrote {args.out / 'loadings.json'} and {args.out / 'pile.png'}")
    return 0
