"""``wlplan plan``: plan N loading cycles with one strategy and execute the plan."""

from __future__ import annotations

import json
import math
from pathlib import Path

from wlplan.engine.commands._args import finite_float
from wlplan.engine.commands._piles import add_pile_args, pile_source_from_args
from wlplan.engine.loaders import DEFAULT_MODEL, MODELS
from wlplan.engine.search import STRATEGIES
from wlplan.engine.settings import DEFAULT_STRATEGY, TREE_DEPTH
from wlplan.models.scenario import DIG_REGION, HORIZON, RECEIVER_POSE, WEIGHTS


def _g(values) -> str:
    return " ".join(f"{v:g}" for v in values)


def register(sub) -> None:
    p = sub.add_parser("plan", help="plan N loading cycles and execute them in the simulator")
    add_pile_args(p)
    p.add_argument("--strategy", default=DEFAULT_STRATEGY,
                   help=f"{', '.join(STRATEGIES[:-1])} or {STRATEGIES[-1]} "
                        f"(default {DEFAULT_STRATEGY})")
    p.add_argument("--depth", type=int, default=None,
                   help=f"tree depth d (default {TREE_DEPTH} for tree; the other strategies "
                        "take 1 only)")
    p.add_argument("--cycles", type=int, default=HORIZON, help=f"horizon N (default {HORIZON})")
    x, y, theta = RECEIVER_POSE
    p.add_argument("--receiver", nargs=3, type=finite_float, metavar=("X", "Y", "THETA"),
                   help=f"dump pose: m, m, deg (default {_g((x, y, math.degrees(theta)))})")
    r = DIG_REGION
    p.add_argument("--region", nargs=4, type=finite_float,
                   metavar=("XMIN", "XMAX", "YMIN", "YMAX"),
                   help=f"dig region, m (default {_g((r.x_min, r.x_max, r.y_min, r.y_max))})")
    p.add_argument("--weights", nargs=3, type=finite_float, metavar=("W_M", "W_T", "W_W"),
                   help=f"objective weights on mass, time and work (default {_g(WEIGHTS)})")
    p.add_argument("--closed-loop", action="store_true",
                   help="replan every cycle from the simulated pile")
    p.add_argument("--model", choices=MODELS, default=DEFAULT_MODEL,
                   help="world model: the shipped networks, or the simulator itself (slow)")
    p.add_argument("--evaluator", choices=("batched", "serial"), default="batched",
                   help="batched (default) or one prediction at a time, the paper's way")
    p.add_argument("--out", type=Path, default=Path("out/plan"),
                   help="results folder (default out/plan)")
    p.add_argument("--cache-dir", type=Path, default=Path.home() / ".cache" / "wlplan",
                   help="where V-turn tables for non-reference receivers/regions are kept")
    p.add_argument("--json", action="store_true", help="print the result record")
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    from tqdm import tqdm
    from wlplan.engine.commands._args import check_out_dir
    from wlplan.engine.evaluators import BatchedEvaluator, SerialEvaluator
    from wlplan.engine.evaluators import run as drive
    from wlplan.engine.execute import closed_loop, replay
    from wlplan.engine.loaders import load_model, vturn_table_for, vturn_table_path
    from wlplan.engine.records import search_record
    from wlplan.engine.results import check_search_outputs, write_search_outputs
    from wlplan.engine.search import plan

    settings = _settings(args)
    check_out_dir(args.out)
    check_search_outputs(args.out)
    table = vturn_table_path(settings, args.cache_dir)
    if table is not None and not table.exists():  # it will be built and saved there
        check_out_dir(args.cache_dir, "--cache-dir")
    hf = settings.pile.load()
    settings.check_site(hf)  # everything is validated before anything is written
    model = load_model(args.model)
    vturn = vturn_table_for(settings, args.cache_dir)
    cls = SerialEvaluator if args.evaluator == "serial" else BatchedEvaluator
    ev = cls(model, vturn)
    depth = settings.depth
    kw = dict(strategy=settings.strategy, depth=depth, horizon=settings.horizon,
              settings=settings.evaluation())
    t0 = time.perf_counter()
    with tqdm(total=args.cycles, desc=f"{args.strategy} d={depth}", unit="cycle",
              disable=args.json) as bar:
        kw["on_cycle"] = lambda n: bar.update(1)
        if args.closed_loop:
            result, executed = drive(closed_loop(hf, vturn, **kw), ev)
        else:
            result = drive(plan(hf, **kw), ev)
            executed = None
    wall = time.perf_counter() - t0
    if executed is None:
        executed = replay(hf, result.cycles, vturn)
    # serial and batched differ in the last float32 bits (a batch's rounding): say which
    rec = search_record(settings=settings, plan=result, executed=executed,
                        counters=ev.counters.as_dict(), wall_s=wall, world_model=model.identity,
                        evaluator=args.evaluator)
    write_search_outputs(args.out, rec, hf, result, executed, settings)
    if args.json:
        print(json.dumps(rec.to_json(), allow_nan=False))
    else:
        print_summary(rec, args.out)
    return 0


def _settings(args):
    """The SearchSettings the command line asks for (validated: InputError if not)."""
    from wlplan.engine.settings import SearchSettings
    from wlplan.models.scenario import Region

    given = {}
    if args.receiver is not None:
        rx, ry, rth = args.receiver
        given["receiver"] = (rx, ry, math.radians(rth))
    if args.region is not None:
        given["region"] = Region(*args.region)
    if args.weights is not None:
        given["weights"] = tuple(args.weights)
    depth = args.depth if args.depth is not None else (
        TREE_DEPTH if args.strategy == "tree" else 1)
    return SearchSettings(pile=pile_source_from_args(args), strategy=args.strategy,
                          depth=depth, horizon=args.cycles, closed_loop=args.closed_loop,
                          **given)


def print_summary(rec, out: Path) -> None:
    print(f"{rec.pile} · {rec.strategy} d={rec.depth} · N={len(rec.cycles)}"
          f"{' · closed loop' if rec.closed_loop else ''}")
    print(f"{'':10} {'M [t]':>8} {'T [s]':>8} {'W [MJ]':>8}   (load / V-turns / total)")
    for key in ("predicted", "executed"):
        t = getattr(rec.totals, key)
        vt = (t.vturn1.T_s + t.vturn2.T_s, t.vturn1.W_J + t.vturn2.W_J)
        print(f"{key:10} {t.load.M_kg / 1e3:8.1f} {t.load.T_s:8.0f} "
              f"{t.load.W_J / 1e6:8.2f}   V-turns {vt[0]:.0f} s {vt[1] / 1e6:.2f} MJ   "
              f"total {t.total.T_s:.0f} s {t.total.W_J / 1e6:.2f} MJ")
    p = rec.predictions
    print(f"predictions requested {p.requested}, computed {p.computed}; "
          f"wall-clock {rec.wall_clock_s:.1f} s; wrote {out}")
