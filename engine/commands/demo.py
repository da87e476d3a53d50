"""``wlplan demo``: the reference scenario as one job (the README's main command).

Pile 0 of SPEC §2, N = 15: the nominal, max-loading, greedy and tree (d = 4)
strategies planned together as one job graph with the shipped world model, every
plan executed in the reference simulator, and a Table-2-like table printed,
predicted beside executed.

The job graph runs in this process unless ``--workers K`` asks for the embedded
Ray: it is one pile, about 3 s of planning on one core, against at least 5.8 s for
Ray's own start, its workers' start and its shutdown on the two-core machine of
docs/benchmarks.md (``bench_demo.py``'s floor), so Ray would only add to it. A
second process (``engine.finish.Aside``) executes and draws each search as soon
as the job graph has planned it, on the other core.
"""

from __future__ import annotations

import os
from pathlib import Path

from wlplan.engine.loaders import DEFAULT_MODEL, MODELS
from wlplan.engine.settings import TREE_DEPTH
from wlplan.models.scenario import HORIZON

REFERENCE_JOB = {
    "name": "reference",
    "horizon": HORIZON,
    "plots": True,
    "sweep": [{"piles": [0], "strategies": ["nominal", "max-loading", "greedy", "tree"],
               "depths": [TREE_DEPTH]}],
}


def reference_job(*, seed: int = 0, cycles: int = HORIZON, model: str = DEFAULT_MODEL):
    """The demo's job (an engine.job.Job): pile ``seed``, horizon ``cycles``, the four
    strategies, the tree at d = min(TREE_DEPTH, cycles), with the world model ``model``."""
    from wlplan.engine.job import parse_job

    spec = dict(REFERENCE_JOB, model=model, horizon=cycles)
    spec["sweep"] = [dict(REFERENCE_JOB["sweep"][0], piles=[seed],
                          depths=[min(TREE_DEPTH, cycles)])]
    return parse_job(spec, name="reference")


def register(sub) -> None:
    p = sub.add_parser("demo", help="plan the reference scenario (pile 0, four strategies)")
    p.add_argument("--seed", type=int, default=0, help="reference pile seed")
    p.add_argument("--cycles", type=int, default=HORIZON, help=f"horizon N (default {HORIZON})")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="results folder")
    p.add_argument("--workers", type=int, default=0,
                   help="Ray worker actors (default 0: planned in this process, the plans "
                        "executed and drawn beside it in a second one)")
    p.add_argument("--model", choices=MODELS, default=DEFAULT_MODEL,
                   help="world model (oracle = the simulator itself: exact but slow)")
    p.add_argument("--fresh", action="store_true",
                   help="run every search again, even one whose finished result is in the "
                        "results folder (the state cache still serves what it holds)")
    p.set_defaults(func=run)


def run(args) -> int:
    from wlplan.engine.commands._args import check_out_dir
    from wlplan.engine.runner import run_job
    from wlplan.engine.tables import print_job_summary
    from wlplan.models.errors import InputError

    if args.workers is not None and args.workers < 0:
        raise InputError(f"--workers must be >= 0, got {args.workers}")
    if args.cycles < 1:
        raise InputError(f"--cycles must be >= 1, got {args.cycles}")
    check_out_dir(args.out)
    job = reference_job(seed=args.seed, cycles=args.cycles, model=args.model)
    aside = args.workers == 0 and (os.cpu_count() or 1) >= 2
    records = run_job(job, args.out, workers=args.workers, reuse=not args.fresh, aside=aside)
    print(f"reference scenario, pile {args.seed}, N = {args.cycles} "
          f"(paper Table 2: greedy 64.4 t; 197 s / 6.2 MJ loading, 421 s / 9.3 MJ V-turns, "
          f"694 s / 15.5 MJ total)")
    print_job_summary(records, args.out)
    return 0
