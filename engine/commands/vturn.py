"""``wlplan vturn``: V-turn time and work for one dig pose, direct model and table."""

from __future__ import annotations

import argparse

from wlplan.engine.commands._args import check_png, finite_float, pose_from_args


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "vturn",
        help="V-turn-1/2 time and work for a dig pose (direct model and look-up table)",
        description="Time and work of V-turn-1 (dump -> dig) and V-turn-2 (dig -> dump) for "
        "one dig pose, from the direct model (paper §4.2) and from the look-up table.",
    )
    p.add_argument("--dig", nargs=3, type=finite_float, required=True,
                   metavar=("X", "Y", "THETA"),
                   help="dig pose: x m, y m, heading deg (CCW from +x, pointing into the pile)")
    p.add_argument("--mass", type=finite_float, default=0.0, metavar="TONNES",
                   help="load carried on V-turn-2, tonnes (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE", help="write a PNG of paths and speed/force profiles")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from wlplan.models.errors import InputError
    from wlplan.models.vturn import vturn_cost
    from wlplan.models.vturn_table import VTurnTable

    if args.mass < 0:
        raise InputError(f"--mass must be >= 0 tonnes, got {args.mass}")
    if args.plot is not None:
        check_png(args.plot, "--plot", example="vturn.png")
    pose = pose_from_args(*args.dig)
    mass = args.mass * 1000.0
    table = VTurnTable.open_or_build()
    looked = table.lookup([pose], mass)  # first: its range check names a bad pose clearly
    direct = vturn_cost(pose, mass=mass)
    result = _result(args, direct, {k: float(v[0]) for k, v in looked._asdict().items()})
    if args.plot:
        _plot(direct, args.plot)
        result["plot"] = args.plot
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        _print_table(result)
    return 0


def _result(args, direct, looked: dict) -> dict:
    sw1, sw2 = direct.details.v1.switch, direct.details.v2.switch
    return {
        "dig": {"x_m": args.dig[0], "y_m": args.dig[1], "theta_deg": args.dig[2]},
        "mass_t": args.mass,
        "direct": {"t1_s": direct.t1, "w1_MJ": direct.w1 / 1e6,
                   "t2_s": direct.t2, "w2_MJ": direct.w2 / 1e6},
        "table": {"t1_s": looked["t1"], "w1_MJ": looked["w1"] / 1e6,
                  "t2_s": looked["t2"], "w2_MJ": looked["w2"] / 1e6},
        "switchback_v1": _pose_json(sw1),
        "switchback_v2": _pose_json(sw2),
        # which V shape won: the switch-back heading sector (models.vturn.vturn_branches)
        "branch": {"v1": direct.details.v1.sector, "v2": direct.details.v2.sector},
        "legs_m": {"v1": direct.details.v1.lengths.tolist(),
                   "v2": direct.details.v2.lengths.tolist()},
    }


def _pose_json(pose) -> dict:
    import math

    return {"x_m": float(pose[0]), "y_m": float(pose[1]), "theta_deg": math.degrees(pose[2])}


def _print_table(r: dict) -> None:
    d, t = r["direct"], r["table"]
    print(f"dig pose x={r['dig']['x_m']:.2f} m y={r['dig']['y_m']:.2f} m "
          f"theta={r['dig']['theta_deg']:.1f} deg, load {r['mass_t']:.2f} t")
    print(f"{'':12s}{'V1 time [s]':>12s}{'V1 work [MJ]':>14s}{'V2 time [s]':>13s}"
          f"{'V2 work [MJ]':>14s}")
    for name, v in (("direct", d), ("table", t)):
        print(f"{name:12s}{v['t1_s']:12.2f}{v['w1_MJ']:14.4f}{v['t2_s']:13.2f}{v['w2_MJ']:14.4f}")
    for k in ("v1", "v2"):
        sw = r[f"switchback_{k}"]
        legs = r["legs_m"][k]
        print(f"switch-back {k.upper()}: x={sw['x_m']:.2f} m y={sw['y_m']:.2f} m "
              f"theta={sw['theta_deg']:.1f} deg (branch {r['branch'][k]}); legs "
              f"{legs[0]:.1f} m reverse + {legs[1]:.1f} m forward")
    if "plot" in r:
        print(f"plot written to {r['plot']}")


def _plot(direct, out: str) -> None:
    """Paths with switch-backs and boxes, and speed/force per V-turn (paper Figs. 6-7)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from wlplan.models.vturn import leg_profile

    det = direct.details
    fig = plt.figure(figsize=(11, 8))
    ax = fig.add_subplot(1, 2, 1)
    for path, colour, name in ((det.v1, "goldenrod", "V-turn-1"), (det.v2, "c", "V-turn-2")):
        pts = path.points()
        ax.plot(*pts[0].T, "--", color=colour, label=f"{name} reverse")
        ax.plot(*pts[1].T, "-", color=colour, label=f"{name} forward")
        box = np.vstack([path.box, path.box[:1]])
        ax.fill(*box.T, color="grey", alpha=0.15)
        ax.plot(*path.switch[:2], "o", color=colour)
        for pose in (path.start, path.switch):
            h = np.array([np.cos(pose[2]), np.sin(pose[2])])
            ax.plot(*np.stack([pose[:2], pose[:2] + 2.0 * h]).T, "k:", lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7, loc="best")
    ax.set_title("paths, switch-backs (dots) and their boxes")
    for row, (path, mass, name) in enumerate(((det.v1, 0.0, "V-turn-1"),
                                              (det.v2, det.mass, "V-turn-2"))):
        _plot_profile(fig.add_subplot(2, 2, 2 + 2 * row), path, mass, name, det.params,
                      leg_profile)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _plot_profile(ax, path, mass, name, params, leg_profile) -> None:
    t0, ts, vs, fs = 0.0, [], [], []
    for leg, length in enumerate(path.lengths):
        prof = leg_profile(length, mass, approach=(name == "V-turn-1" and leg == 1), p=params)
        ts.append(prof.t + t0)
        vs.append(prof.v * 3.6)
        fs.append(prof.f / 1e3)
        t0 += prof.time
    import numpy as np

    ax.plot(np.concatenate(ts), np.concatenate(vs), "b-", label="speed [km/h]")
    ax.set_ylabel("speed [km/h]", color="b")
    ax.set_xlabel("time [s]")
    ax2 = ax.twinx()
    ax2.plot(np.concatenate(ts), np.concatenate(fs), "r-", lw=0.8)
    ax2.set_ylabel("traction force [kN]", color="r")
    ax.set_title(f"{name}: {t0:.1f} s, load {mass / 1000:.1f} t")
