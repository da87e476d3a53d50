"""Serial search vs the distributed engine, side by side in one run (issue 6 benchmarks).

    python benchmarks/bench_engine.py [--quick] [--model neural|oracle]

(a) pile 0, tree d = 4, N = 15: the serial evaluator (the paper's way) against
    the engine with 1 and 2 Ray workers, same job, same machine, one run.
(b) the engine on 10 piles × d ∈ {1, 2, 4, 8}, N = 15, as one job graph, with
    1 and 2 workers; the serial time estimated from (a)'s per-prediction cost.
Reports wall-clock, predictions per second, cache hit rate and peak memory (the
driver's plus every worker process's peak RSS). ``--quick`` shrinks both to a
smoke test (N = 2, two piles) so the test suite can run this script.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def _serial(model, table, horizon: int, depth: int) -> tuple[float, int]:
    from engine.evaluators import SerialEvaluator, run
    from engine.search import plan
    from models.pile import reference_pile

    ev = SerialEvaluator(model, table)
    t0 = time.perf_counter()
    run(plan(reference_pile(0), strategy="tree", depth=depth, horizon=horizon), ev)
    return time.perf_counter() - t0, ev.counters.requested


def _peak_rss_mb(pids) -> float:
    """Peak resident memory of this process plus the given worker processes, MB."""
    total = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    total += int(line.split()[1]) / 1024
        except OSError:
            pass
    return total


def _engine(job_dict, model, workers: int, out: Path) -> dict:
    import json

    from engine.job import parse_job
    from engine.runner import run_job

    t0 = time.perf_counter()
    recs = run_job(parse_job(job_dict), out, workers=workers, model=model, progress=False)
    wall = time.perf_counter() - t0
    summary = json.loads((out / "job.json").read_text())
    req = sum(r["predictions"]["requested"] for r in recs.values())
    comp = sum(r["predictions"]["computed"] for r in recs.values())
    pids = [w["pid"] for w in summary["workers"]]
    return {"wall": wall, "requested": req, "computed": comp, "searches": len(recs),
            "mem_mb": _peak_rss_mb(pids), "hit_rate": 1 - comp / max(req, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny smoke-test budget")
    ap.add_argument("--model", choices=("neural", "oracle"), default="neural")
    ap.add_argument("--serial-from", nargs=2, type=float, metavar=("SECONDS", "PREDICTIONS"),
                    help="reuse a serial measurement of (a) instead of timing it again")
    args = ap.parse_args(argv)

    import numpy as np

    from engine.runner import load_model
    from models.vturn_table import VTurnTable
    from models.world_model import OracleWorldModel

    model = (OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))
             if args.model == "oracle" else load_model("neural"))
    table = VTurnTable.open_or_build(progress=False)
    horizon, depth = (2, 2) if args.quick else (15, 4)
    piles = [0, 1] if args.quick else list(range(10))
    depths = [1, 2] if args.quick else [1, 2, 4, 8]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; world model {model.identity}")

    if args.serial_from:
        t_serial, n_serial = args.serial_from[0], int(args.serial_from[1])
        print("    (serial figure reused from an earlier run, not re-timed)")
    else:
        t_serial, n_serial = _serial(model, table, horizon, depth)
    per_pred = t_serial / max(n_serial, 1)
    print(f"(a) pile 0, tree d={depth}, N={horizon}")
    print(f"    serial evaluator: {t_serial:8.2f} s  {n_serial} predictions "
          f"({per_pred * 1e3:.2f} ms each)")
    job_a = {"model": args.model, "horizon": horizon,
             "sweep": [{"piles": [0], "strategies": ["tree"], "depths": [depth]}]}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            r = _engine(job_a, model, workers, Path(tmp) / f"a{workers}")
            print(f"    engine, {workers} worker(s): {r['wall']:8.2f} s  requested "
                  f"{r['requested']}, computed {r['computed']} (hit rate "
                  f"{r['hit_rate']:.0%})  speed-up x{t_serial / r['wall']:.1f}")
        job_b = {"model": args.model, "horizon": horizon,
                 "sweep": [{"piles": piles, "strategies": ["tree"], "depths": depths}]}
        print(f"(b) {len(piles)} piles x d in {depths}, N={horizon}: one job graph")
        for workers in (1, 2):
            r = _engine(job_b, model, workers, Path(tmp) / f"b{workers}")
            est = r["requested"] * per_pred
            print(f"    engine, {workers} worker(s): {r['wall']:8.2f} s  {r['searches']} "
                  f"searches, requested {r['requested']}, computed {r['computed']} "
                  f"(hit rate {r['hit_rate']:.0%}), {r['requested'] / r['wall']:.0f} "
                  f"requested predictions/s, peak memory {r['mem_mb']:.0f} MB; serial "
                  f"estimate {est:.0f} s (x{est / r['wall']:.0f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
