"""``wlplan simulate``: one loading in the reference simulator."""

from __future__ import annotations

import json
import math

from wlplan.engine.commands._args import check_png, finite_float, pose_from_args
from wlplan.engine.commands._piles import add_pile_args, pile_from_args


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run one loading in the reference simulator")
    add_pile_args(p)
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--dig", nargs=3, type=finite_float, metavar=("X", "Y", "THETA"),
        help="dig pose: x m, y m, heading deg (CCW from +x)",
    )
    where.add_argument(
        "--candidate", type=int, default=None,
        help="index of a listup candidate in the dig region (default: 0)",
    )
    p.add_argument(
        "--action", nargs=4, type=finite_float, default=(1.0, 0.0, 0.5, 0.5),
        metavar=("P1", "P2", "P3", "P4"),
        help="a_load in [0,1]^4: lift threshold, lift span, tilt threshold, tilt span",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE", default=None,
                   help="write a PNG of the loading: edge path, dig force, lift and curl, "
                        "fill, and the cut it leaves")
    p.set_defaults(func=run)


def run(args) -> int:
    from wlplan.models.errors import InputError
    from wlplan.models.listup import listup
    from wlplan.models.scenario import load_cost
    from wlplan.models.simulator import check_action, simulate

    hf = pile_from_args(args)
    a = check_action(args.action)
    if args.plot is not None:
        check_png(args.plot, "--plot", example="loading.png")
    if args.dig is not None:
        pose = pose_from_args(*args.dig)
    else:
        cands = listup(hf)
        i = 0 if args.candidate is None else args.candidate
        if len(cands) == 0:
            raise InputError("no dig candidates in the dig region: the pile has no edge "
                             "inside it; give a pose with --dig X Y THETA")
        if not 0 <= i < len(cands):
            raise InputError(f"candidate {i} does not exist: listup found {len(cands)} "
                             f"(0..{len(cands) - 1})")
        pose = tuple(cands[i])
    r = simulate(hf, pose, a, trace=args.plot is not None)
    out = {
        "pose": {"x_m": pose[0], "y_m": pose[1], "theta_deg": math.degrees(pose[2])},
        "a_load": a.tolist(),
        "mass_kg": r.mass,
        "time_s": r.time,
        "work_J": r.work,
        "load_cost": float(load_cost(r.mass, r.time, r.work)),
        "ended_by": r.event,
        "volume_m3": {
            "pile_before": r.volume_before,
            "pile_after": r.volume_after,
            "bucket": r.volume,
            "spilled": r.spilled,
            "balance": r.balance,
        },
    }
    if args.plot is not None:
        from wlplan.engine.plots import plot_loading

        plot_loading(hf, pose, a, r, args.plot)
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(out, allow_nan=False))
        return 0
    print(
        f"dig pose  x {pose[0]:.2f} m  y {pose[1]:.2f} m  heading {math.degrees(pose[2]):.1f} deg"
    )
    print(f"a_load    {', '.join(f'{v:.3f}' for v in a)}")
    print(f"M {r.mass / 1000:.3f} t   T {r.time:.2f} s   W {r.work / 1e6:.3f} MJ"
          f"   w'P_load {out['load_cost']:.3f}")
    print(
        f"volume    before {r.volume_before:.4f} m3 = after {r.volume_after:.4f} m3 "
        f"+ bucket {r.volume:.4f} m3  (balance {r.balance:+.2e} m3, spilled {r.spilled:.3f} m3)"
    )
    print(f"dig ended by {r.event}")
    if args.plot is not None:
        print(f"plot written to {args.plot}")
    return 0
