"""``wlplan demo`` into a fresh folder: end to end against its own job graph, and the split.

    python benchmarks/bench_demo.py [--workers K] [--model neural|oracle] [--cycles N]
                                    [--baseline REV] [--repeat K]
    python benchmarks/bench_demo.py --quick        # a smoke test (N = 1)

Runs the README's first command as users run it (a subprocess, into an empty
folder, so nothing is reused) and prints where its end to end went: Python start-up
and imports (until ``run_job`` starts), validating and loading (piles, world
model, V-turn table), with ``--workers K`` starting Ray and until every worker is
ready, the job graph, replaying the plans in the simulator and drawing the plots
after it, writing the results, the rest of ``run_job`` (job.json) and what follows
it (shutting Ray down, printing the table, the interpreter's exit), and beside it
two floors, each in a process of its own: planning's (an interpreter's start, the
command's imports, the pile, the shipped world model with torch's import, the V-turn
table: what any process that plans this job does before its first prediction, so
``1 + floor / job graph`` is the least end to end / job graph a demo planned in one
process can reach) and Ray's own (its start, bare actors, its shutdown).
``--baseline REV`` runs REV's demo the same way (a temporary ``git worktree``),
alternating ``--repeat`` times; the best of each side is compared. The parts in
between come
from the run's ``job.json`` (``phases``, ``engine.runner``). The
check (exit 1 if it fails): every search of the demo finished with its
results.json and plots, and the parts add up to no more than the end to end. The
goal (the engine-speed issue), printed, not enforced: end to end ≤ 2× the job graph.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

from _baseline import add_arguments, baseline_path
from _machine import machine_line

GOAL = 2.0  # end to end / job graph


def demo_once(args, *, pythonpath: str | None = None) -> dict | None:
    """One ``wlplan demo`` into an empty folder, in a subprocess (``pythonpath``: another
    revision's, from ``_baseline.baseline_path``): its end to end, job graph and split,
    and whether it wrote everything; None (after printing why) if it failed."""
    from wlplan.engine.records import JobSummary
    from wlplan.engine.results import PLOT_FILES

    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        cmd = [sys.executable, "-m", "wlplan.engine.cli", "demo", "--out", str(out),
               "--cycles", str(args.cycles), "--model", args.model]
        if args.workers is not None:
            cmd += ["--workers", str(args.workers)]
        t0 = time.time()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        t1 = time.time()
        end_to_end = t1 - t0
        if proc.returncode != 0:
            print(proc.stdout[-2000:] + proc.stderr[-2000:])
            return None
        job = JobSummary.from_json(json.loads((out / "job.json").read_text()), out / "job.json")
        written_at = (out / "job.json").stat().st_mtime  # run_job's end, near enough
        written = all((out / label / name).is_file()
                      for label in job.searches for name in ("results.json", *PLOT_FILES))
    parts = {"Python start-up and imports": written_at - job.total_wall_clock_s - t0}
    where = ("on the workers" if job.workers else
             "in the driver" if not job.finished_aside else
             f"after the job graph (the aside did {job.finished_aside} of 4)")
    names = {"prepare_s": "piles, world model, V-turn table", "ray_start_s": "Ray start",
             "workers_ready_s": "workers ready", "job_graph_s": "job graph",
             "execution_s": f"execution (simulator), {where}", "plots_s": f"plots, {where}",
             "writes_s": "writes"}
    parts.update({names[k]: v for k, v in job.phases.items() if k in names})
    parts["the rest of run_job (job.json)"] = end_to_end - sum(parts.values()) - (t1 - written_at)
    parts["Ray's shutdown, the table, exit"] = t1 - written_at
    ok = written and len(job.searches) == 4 and parts["the rest of run_job (job.json)"] >= 0
    return {"end_to_end": end_to_end, "graph": job.wall_clock_s, "parts": parts, "ok": ok,
            "workers": len(job.workers), "aside": job.finished_aside}


RAY_FLOOR = """
import json, sys, time
t0 = time.perf_counter()
from wlplan.workers.pool import init_ray
init_ray(workers={workers})
import ray
t1 = time.perf_counter()

@ray.remote(num_cpus=1)
class Bare:
    def __init__(self):
        import wlplan.workers.actor  # noqa: F401 - what a worker imports (torch with it)
    def ping(self):
        return 1

ray.get([a.ping.remote() for a in [Bare.remote() for _ in range({workers})]])
t2 = time.perf_counter()
ray.shutdown()
t3 = time.perf_counter()
print(json.dumps({{"start": t1 - t0, "actors": t2 - t1, "shutdown": t3 - t2}}))
"""


PLAN_FLOOR = """
import json, sys, tempfile, time
from pathlib import Path
t0 = time.time()
import wlplan.engine.cli  # noqa: F401 - what the command imports before it runs
from wlplan.engine.commands.demo import reference_job
from wlplan.engine.loaders import load_model, vturn_table_for
t1 = time.time()
job = reference_job(cycles={cycles}, model={model!r})
piles = {{s.pile: s.pile.load() for s in job.searches}}
t2 = time.time()
model = load_model(job.model)
t3 = time.time()
with tempfile.TemporaryDirectory() as tmp:
    vturn = vturn_table_for(job.searches[0], Path(tmp) / "vturn_cache", progress=False)
t4 = time.time()
print(json.dumps({{"t0": t0, "imports": t1 - t0, "pile": t2 - t1, "world model": t3 - t2,
                  "V-turn table": t4 - t3}}), flush=True)
"""


def plan_floor(args) -> dict:
    """Seconds a bare interpreter takes before it could make its first prediction of the
    demo's job, in a subprocess: its start (until its first line runs), the command's
    imports, the pile, the world model (torch's import with it), the V-turn table."""
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    t = time.time()
    proc = subprocess.run([sys.executable, "-c", PLAN_FLOOR.format(model=args.model,
                                                                   cycles=args.cycles)],
                          capture_output=True, text=True, env=env, check=True)
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"start": got.pop("t0") - t, **got}


def ray_floor(workers: int) -> dict:
    """Seconds of the embedded Ray's start (its import included), ``workers`` bare actors
    importing the workers' code until they answer, and Ray's shutdown, in a subprocess."""
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    proc = subprocess.run([sys.executable, "-c", RAY_FLOOR.format(workers=workers)],
                          capture_output=True, text=True, env=env, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=None, help="as `wlplan demo --workers`")
    ap.add_argument("--model", default="neural", help="as `wlplan demo --model`")
    ap.add_argument("--cycles", type=int, default=15, help="horizon N")
    add_arguments(ap, what="its demo")
    ap.add_argument("--quick", action="store_true", help="N = 1: a smoke test")
    args = ap.parse_args(argv)
    if args.quick:
        args.cycles = 1
    print(machine_line())
    mine, base, floors, plan_floors = [], [], [], []
    with baseline_path(args.baseline) if args.baseline else nullcontext() as base_path:
        for _ in range(args.repeat):
            mine.append(demo_once(args))
            if mine[-1] is not None:  # what Ray alone costs, beside a demo run without it
                floors.append(ray_floor(mine[-1]["workers"] or min(os.cpu_count() or 1, 2)))
                plan_floors.append(plan_floor(args))
            if base_path:
                base.append(demo_once(args, pythonpath=base_path))
                if base[-1] is not None:
                    print(f"    baseline {args.baseline}: end to end "
                          f"{base[-1]['end_to_end']:.2f} s, job graph {base[-1]['graph']:.2f} s")
    if any(r is None for r in mine + base):
        print("check: `wlplan demo` exits 0: False")
        return 1
    r = min(mine, key=lambda r: r["end_to_end"])
    print(f"wlplan demo, N = {args.cycles}, {r['workers']} worker(s), model {args.model}: "
          f"end to end {r['end_to_end']:.2f} s, job graph {r['graph']:.2f} s "
          f"(x{r['end_to_end'] / r['graph']:.2f}; goal <= x{GOAL:g}: "
          f"{r['end_to_end'] <= GOAL * r['graph']}){f' (best of {args.repeat})' if base else ''}")
    for name, seconds in r["parts"].items():
        print(f"    {name:<40} {seconds:6.2f} s {100 * seconds / r['end_to_end']:5.1f} %")
    if plan_floors:
        f = min(plan_floors, key=lambda f: sum(f.values()))
        total = sum(f.values())
        print(f"planning's own floor (best of {len(plan_floors)}): "
              + ", ".join(f"{k} {v:.2f} s" for k, v in f.items())
              + f": {total:.2f} s = x{total / r['graph']:.2f} of the job graph; with the job "
              f"graph and nothing after it: x{1 + total / r['graph']:.2f}")
    if floors:
        f = min(floors, key=lambda f: sum(f.values()))
        total = sum(f.values())
        print(f"Ray's own floor, {r['workers'] or min(os.cpu_count() or 1, 2)} bare actor(s) "
              f"(best of {len(floors)}): start "
              f"{f['start']:.2f} s, actors importing the workers' code {f['actors']:.2f} s, "
              f"shutdown {f['shutdown']:.2f} s: {total:.2f} s = x{total / r['graph']:.2f} "
              "of the job graph")
    if base:
        b = min(base, key=lambda r: r["end_to_end"])
        print(f"this / baseline {args.baseline} (best of {args.repeat}): end to end "
              f"{r['end_to_end']:.2f} / {b['end_to_end']:.2f} s = "
              f"x{r['end_to_end'] / b['end_to_end']:.2f}")
    ok = all(x["ok"] for x in mine + base)
    print(f"check: all 4 searches finished with results.json and plots, and the parts add up "
          f"to at most the end to end: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
