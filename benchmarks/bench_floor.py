"""Where a search's compute goes, and the fastest a job could run on these cores.

    python benchmarks/bench_floor.py [--pile 3 --depth 4 --horizon 15] [--job DIR/job.json ...]
    python benchmarks/bench_floor.py --quick        # a smoke test (pile 0, d = 1, N = 2)

1. One whole search (tree, in-process, batched evaluator, one torch thread),
   after a warm-up run: its time and cost per computed prediction, then, in a
   second run with timers on the functions that do the work, the share of its
   time in φ, ψ's encoder, ψ's descent, the write-back and repose correction,
   listup, cutouts, the V-turn look-up and hashing. The check (the script
   exits 1 if it fails): the search's first decision is the one the serial
   evaluator (one prediction at a time, the paper's way) makes at the same pile
   (same pose to 1e-6, action to 1e-5).
2. For each ``--job`` (a ``job.json`` that ``wlplan run`` wrote): the workers'
   busy seconds. They count only evaluation and expansion calls, so the busiest
   worker's is what the job graph would take with a driver and a Ray that cost
   nothing: a floor no scheduling change can go below on that machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

# (module, attribute, label): the functions timed, by the name their callers look
# them up under; a part nested in another is indented
PARTS = [
    ("wlplan.models.networks", "Phi.delta", "phi (network)"),
    ("wlplan.models.networks", "Psi.encode", "psi encoder"),
    ("wlplan.models.neural", "optimal_action", "psi descent (<= 30 steps)"),
    ("wlplan.models.neural", "_write_back", "write-back + repose correction"),
    ("wlplan.models.neural", "relax", "  of which repose"),
    ("wlplan.workers.evaluation", "listup", "listup"),
    ("wlplan.models.neural", "cutout", "cutouts"),
    ("wlplan.models.vturn_table", "VTurnTable.lookup", "V-turn look-up"),
    ("wlplan.models.neural", "balance_removal", "mass balance"),
    ("wlplan.engine.evaluators", "state_hash", "state hashes (SHA-256)"),
]
NETWORKS = ("phi (network)", "psi encoder", "psi descent (<= 30 steps)")


class _Timers:
    """Wall-clock seconds inside each of PARTS while in the ``with`` block.

    A timing wrapper costs about a microsecond per call; cProfile's cost on every
    Python call would inflate the Python-heavy parts (listup, bookkeeping) against
    the networks' few large calls.
    """

    def __enter__(self):
        import importlib

        self.seconds = {label: 0.0 for _, _, label in PARTS}
        self._undo = []
        for module, attr, label in PARTS:
            owner = importlib.import_module(module)
            *path, name = attr.split(".")
            for part in path:
                owner = getattr(owner, part)
            original = getattr(owner, name)
            setattr(owner, name, self._timed(original, label))
            self._undo.append((owner, name, original))
        return self

    def _timed(self, fn, label):
        import functools

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[label] += time.perf_counter() - t0

        return wrapper

    def __exit__(self, *exc):
        for owner, name, original in reversed(self._undo):
            setattr(owner, name, original)


def _first_decision_agrees(hf, model, table, args, first) -> bool:
    """The serial evaluator's first decision for this search equals cycle 1 of ``first``."""
    import numpy as np
    from wlplan.engine.evaluators import SerialEvaluator, run
    from wlplan.engine.search import decide
    from wlplan.models.candidates import Settings

    dec = run(decide(hf, strategy="tree", depth=args.depth, remaining=args.horizon,
                     settings=Settings()), SerialEvaluator(model, table))
    c = dec.candidates
    return (np.allclose(c.poses[dec.index], first.pose, rtol=0, atol=1e-6)
            and np.allclose(c.a_load[dec.index], first.a_load, rtol=0, atol=1e-5))


def _job_floor(path: Path) -> str:
    from wlplan.engine.records import JobSummary

    s = JobSummary.from_json(json.loads(path.read_text()), path)
    busy = [w.busy_s for w in s.workers]
    graph = s.wall_clock_s
    if not busy:
        return f"{path}: no workers recorded (an in-process or fully reused run)"
    comp = s.computed_this_run.predictions if s.computed_this_run else 0
    per = sum(busy) / comp * 1e3 if comp else float("nan")
    return (f"{path}: job graph {graph:.1f} s, {len(busy)} worker(s) busy "
            f"{', '.join(f'{b:.1f}' for b in busy)} s ({sum(busy) / len(busy) / graph:.0%} of "
            f"the graph); floor (busiest worker, no overhead) {max(busy):.1f} s; "
            f"{per:.3f} core-ms per computed prediction")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pile", type=int, default=3)
    ap.add_argument("--depth", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=15)
    ap.add_argument("--job", type=Path, nargs="*", default=[],
                    help="job.json files written by `wlplan run`")
    ap.add_argument("--quick", action="store_true", help="pile 0, d = 1, N = 2: a smoke test")
    args = ap.parse_args(argv)
    if args.quick:
        args.pile, args.depth, args.horizon = 0, 1, 2

    import torch
    from wlplan.engine.evaluators import BatchedEvaluator, run
    from wlplan.engine.loaders import load_model
    from wlplan.engine.search import plan
    from wlplan.models.candidates import Settings
    from wlplan.models.pile import reference_pile
    from wlplan.models.vturn_table import VTurnTable

    torch.set_num_threads(1)
    model = load_model("neural")
    table = VTurnTable.open_or_build(progress=False)
    hf = reference_pile(args.pile)

    def search():
        ev = BatchedEvaluator(model, table)
        t0 = time.perf_counter()
        res = run(plan(hf, strategy="tree", depth=args.depth, horizon=args.horizon,
                       settings=Settings()), ev)
        return res, ev.counters, time.perf_counter() - t0

    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (torch 1 thread), Python "
          f"{platform.python_version()}; world model {model.identity}")
    search()  # warm-up: Numba's cached kernels, torch's first calls
    result, counters, wall = search()
    with _Timers() as timers:
        _, _, wall_t = search()
    print(f"pile {args.pile}, tree d={args.depth}, N={args.horizon}, in-process, one core: "
          f"{wall:.2f} s, {counters.computed} computed predictions, "
          f"{wall / max(counters.computed, 1) * 1e3:.3f} ms each (timed run: {wall_t:.2f} s)")
    for label, seconds in timers.seconds.items():
        print(f"    {label:<38} {seconds:7.2f} s {100 * seconds / wall_t:5.1f} %")
    nets = sum(timers.seconds[k] for k in NETWORKS)
    print(f"    {'networks (phi, psi encoder, descent)':<38} {nets:7.2f} s "
          f"{100 * nets / wall_t:5.1f} %")
    for path in args.job:
        print(_job_floor(path))
    serial = _first_decision_agrees(hf, model, table, args, result.cycles[0])
    print(f"check: the first decision equals the serial evaluator's: {serial}")
    return 0 if serial else 1


if __name__ == "__main__":
    raise SystemExit(main())
