"""The coordinator's own cost: where the CPU goes while a job graph runs on Ray workers.

    python benchmarks/bench_driver.py [--piles 0-3] [--depths 2 4] [--horizon 15]
                                      [--workers 2] [--baseline REV] [--repeat K]
    python benchmarks/bench_driver.py --job examples/study.toml --piles 3 ...
    python benchmarks/bench_driver.py --quick        # a smoke test (1 pile, d = 1, N = 2,
                                                     # in this process: no Ray)

One job (tree search on ``--piles`` × ``--depths``, N = ``--horizon``, the shipped
world model; or the job file ``--job``, every sweep on ``--piles`` where given, without
plots or saved piles) runs with ``--workers`` Ray workers in a fresh process, into a fresh
results folder. Per run it prints the job graph's wall-clock; the CPU seconds spent
during the job graph by the driver process (all its threads: the coordinator, the
cache's writer, Ray's client), by the workers and by Ray's own processes, read from
``/proc``; each worker's busy seconds (``job.json``: how evenly the job graph's end
falls on them); the state cache's size on disk; and a replay of the finished job through
that cache (``reuse=False``: every answer is read back, nothing is computed). On two
cores the driver's CPU is taken from the workers (Ray runs them at nice 15), so it
is the thin-coordinator figure of the engine-speed issue. Where the job's piles go
to the workers whole (``engine.shards``, ``--schedule auto``'s choice for two or more
piles per worker), each pile's coordinator runs in a worker and its CPU is the
workers'.

``--baseline REV`` runs the same protocol with git revision REV (a temporary ``git
worktree`` imported ahead of the installed package), alternating with this code
``--repeat`` times; this code then runs with REV's world-model weights, so that both
sides plan the same job with the same model and what differs is the coordinator.
Checks (the script exits 1 if one fails): every search's plan equals the baseline's
(dig poses within 1e-6, actions within 1e-5) and the replay computes no prediction.
"""

from __future__ import annotations

import argparse
import sys
from contextlib import nullcontext
from pathlib import Path

from _baseline import add_arguments, baseline_path, baseline_weights, run_protocol
from _machine import machine_line

# The windows a revision's code cuts (stdin: nothing): every revision has these names.
_WINDOWS = r'''
import json
import wlplan.models.window as W
print(json.dumps({k: [getattr(W, k).n, getattr(W, k).side, getattr(W, k).back]
                  for k in ("PHI_WINDOW", "PSI_WINDOW")}))
'''


# The protocol, run in a fresh process by this code and by the baseline's (stdin: the
# job and the worker count; stdout: one JSON line). It uses only what every revision
# since the coordinator has: run_job, parse_job, load_model, Coordinator.run; and where a
# revision has them, whole piles on the workers (engine.shards.Shards.run, which the job graph
# then is, in place of the coordinator's in this process).
_RUN = r'''
import json, os, sys, tempfile, time
from pathlib import Path

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
from wlplan.engine import coordinator
from wlplan.engine.job import parse_job
from wlplan.engine.loaders import load_model
from wlplan.engine.runner import run_job

HZ = os.sysconf("SC_CLK_TCK")


def cpu_by_kind():
    """CPU seconds so far of this process and every process below it, by kind."""
    kids, out = {}, {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
            name = text[text.index("(") + 1 : text.rindex(")")]
            f = text.rsplit(")", 1)[1].split()
            kids.setdefault(int(f[1]), []).append((int(stat.parent.name), name,
                                                   (int(f[11]) + int(f[12])) / HZ))
        except (OSError, ValueError, IndexError):
            pass
    me = os.times()
    out[(os.getpid(), "driver")] = me.user + me.system
    todo = [os.getpid()]
    while todo:
        for pid, name, cpu in kids.get(todo.pop(), []):
            out[(pid, name)] = cpu
            todo.append(pid)
    return out


seen = {}


def timed(run):
    def timed_run(self, *args):
        a, t0 = cpu_by_kind(), time.perf_counter()
        done = run(self, *args)
        seen["graph_s"] = time.perf_counter() - t0
        kinds = {}
        for (pid, name), cpu in cpu_by_kind().items():
            kind = ("driver" if name == "driver" else "workers"
                    if name.startswith("ray::Evaluation") else "Ray")
            kinds[kind] = kinds.get(kind, 0.0) + cpu - a.get((pid, name), 0.0)
        seen["cpu_s"] = kinds
        return done
    return timed_run


coordinator.Coordinator.run = timed(coordinator.Coordinator.run)
try:
    from wlplan.engine import shards
    shards.Shards.run = timed(shards.Shards.run)
except ImportError:  # a revision before whole piles on the workers
    pass
spec = json.loads(sys.stdin.read())
model = load_model("neural")
if spec.get("weights"):  # another weights folder through this revision's code
    from wlplan.models.neural import NeuralWorldModel
    model = NeuralWorldModel.load(spec["weights"])
with tempfile.TemporaryDirectory() as tmp:
    out = Path(tmp) / "out"
    recs = run_job(parse_job(spec["job"]), out, workers=spec["workers"], model=model,
                   progress=False, reuse=False)
    first = dict(seen)
    busy = [w["busy_s"] for w in json.loads((out / "job.json").read_text())["workers"]]
    size = sum(f.stat().st_size for f in (out / "cache.zarr").rglob("*") if f.is_file())
    again = run_job(parse_job(spec["job"]), out, workers=spec["workers"], model=model,
                    progress=False, reuse=False)
plans = {}
for label, r in recs.items():
    plans[label] = [[*c.dig_pose.rad(), *map(float, c.a_load)] for c in r.cycles]
print(json.dumps({
    "graph_s": first["graph_s"], "cpu_s": first["cpu_s"], "busy_s": busy, "store_bytes": size,
    "replay_s": seen["graph_s"], "replay_cpu_s": seen["cpu_s"],
    "computed": sum(r.predictions.computed for r in recs.values()),
    "replay_computed": sum(r.predictions.computed for r in again.values()),
    "plans": plans, "model": model.identity,
}))
'''


def _parse_piles(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(v) for v in text.split(",")]


def _job_file(path: Path, piles: list[int] | None) -> dict:
    """The job file at ``path`` as a dict, every sweep on ``piles`` where given, without
    plots or saved piles (what the driver does while the job graph runs is measured)."""
    import tomllib

    try:
        job = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SystemExit(f"bench_driver: cannot read the job file {path}: {exc}") from None
    job.update(save_piles=False, plots=False)
    for sweep in job.get("sweep", []) if isinstance(job.get("sweep"), list) else []:
        if isinstance(sweep, dict):
            sweep.pop("save_piles", None)
            if piles:
                sweep["piles"] = piles
    from wlplan.engine.job import parse_job
    from wlplan.models.errors import InputError

    try:  # here, before any run: a bad job is one line, not a worker's traceback
        parse_job(job)
    except InputError as exc:
        raise SystemExit(f"bench_driver: {path}: {exc}") from None
    return job


def run_once(spec: dict, *, pythonpath: str | None = None) -> dict:
    """The protocol in a fresh process; ``pythonpath`` puts another ``wlplan`` first."""
    return run_protocol(_RUN, spec, pythonpath=pythonpath)


def same_plans(a: dict, b: dict) -> bool:
    """The same decisions: every dig pose within 1e-6 and every action within 1e-5."""
    import numpy as np

    if a.keys() != b.keys():
        return False
    for label in a:
        x, y = np.array(a[label]), np.array(b[label])
        if x.shape != y.shape or not (np.allclose(x[:, :3], y[:, :3], rtol=0, atol=1e-6)
                                      and np.allclose(x[:, 3:], y[:, 3:], rtol=0, atol=1e-5)):
            return False
    return True


def _line(who: str, r: dict) -> str:
    cpu = r["cpu_s"]
    return (f"    {who}: job graph {r['graph_s']:6.2f} s; CPU during it: driver "
            f"{cpu.get('driver', 0):5.2f} s, workers {cpu.get('workers', 0):5.2f} s, Ray "
            f"{cpu.get('Ray', 0):4.2f} s; "
            + (f"workers busy {' / '.join(f'{b:.1f}' for b in r['busy_s'])} s; "
               if r.get("busy_s") else "")
            + f"store {r['store_bytes'] / 2**20:6.1f} MB; replay "
            f"{r['replay_s']:5.2f} s (driver CPU {r['replay_cpu_s'].get('driver', 0):.2f} s)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--piles", type=_parse_piles, default=None,
                    help="reference pile seeds: 0-3 or 0,3,5 (default 0-3, or the job file's)")
    ap.add_argument("--job", type=Path, default=None, metavar="TOML",
                    help="a job file to run instead of the tree-search sweep")
    ap.add_argument("--depths", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--horizon", type=int, default=15)
    ap.add_argument("--workers", type=int, default=2,
                    help="Ray workers (0: the job graph in the driver's process, no Ray)")
    add_arguments(ap, what="the same job")
    ap.add_argument("--quick", action="store_true", help="1 pile, d = 1, N = 2: a smoke test")
    args = ap.parse_args(argv)
    if args.quick:
        args.piles, args.depths, args.horizon, args.workers = [0], [1], 2, 0
    if args.job is not None:
        job, what = _job_file(args.job, args.piles), f"{args.job}"
        if args.piles:
            what += f", every sweep on piles {args.piles}"
    else:
        args.piles = args.piles or [0, 1, 2, 3]
        job = {"model": "neural", "horizon": args.horizon, "save_piles": False,
               "plots": False, "sweep": [{"piles": args.piles, "strategies": ["tree"],
                                          "depths": args.depths}]}
        what = f"piles {args.piles} x tree d in {args.depths}, N={args.horizon}"
    spec = {"workers": args.workers, "job": job}
    print(machine_line(f"{args.workers} Ray worker(s)"))
    print(f"{what}, {args.workers} worker(s), into a fresh folder, then replayed through "
          "its cache")
    mine, base = [], []
    with baseline_path(args.baseline) if args.baseline else nullcontext() as base_path:
        if base_path:  # the baseline's model through this code
            theirs, ours = (run_protocol(_WINDOWS, {}, pythonpath=p) for p in (base_path, None))
            if theirs != ours:
                print(f"bench_driver: baseline {args.baseline} cuts the model windows {theirs}, "
                      f"this code {ours}: its weights cannot plan through this code's "
                      "workers; choose a baseline that cuts this code's windows",
                      file=sys.stderr)
                return 2
            spec["weights"] = str(baseline_weights(base_path))
        for _ in range(args.repeat):
            mine.append(run_once(spec))
            print(_line("this code", mine[-1]))
            if base_path:
                base.append(run_once(spec, pythonpath=base_path))
                print(_line(f"baseline {args.baseline}", base[-1]))
    ok = True
    replay_ok = all(r["replay_computed"] == 0 for r in mine + base)
    print(f"check: the replays computed no prediction: {replay_ok}")
    ok &= replay_ok
    if base:
        def best(runs, key):
            return min(r[key] for r in runs)

        def driver(runs):
            return min(r["cpu_s"].get("driver", 0.0) for r in runs)

        print(f"this / baseline (best of {args.repeat}): job graph "
              f"{best(mine, 'graph_s') / best(base, 'graph_s'):.2f}, driver CPU "
              f"{driver(mine) / max(driver(base), 1e-9):.2f}, store "
              f"{best(mine, 'store_bytes') / best(base, 'store_bytes'):.2f}, replay "
              f"{best(mine, 'replay_s') / best(base, 'replay_s'):.2f}")
        same = all(same_plans(m["plans"], b["plans"]) for m, b in zip(mine, base, strict=True))
        print(f"check: every plan has the baseline's decisions (poses 1e-6, actions 1e-5; "
              f"both with model {base[0]['model']}): {same}")
        ok &= same
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
