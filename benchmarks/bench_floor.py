"""Where a search's compute goes, and the fastest a job could run on these cores.

    python benchmarks/bench_floor.py [--piles 0-9 --depth 4 --horizon 15] [--pile 3]
                                     [--baseline REV] [--repeat K] [--job DIR/job.json ...]
                                     [--own PILES]
    python benchmarks/bench_floor.py --quick        # a smoke test (pile 0, d = 1, N = 2)

1. The ms per computed prediction in one process: one tree search per pile of
   ``--piles`` (in-process, batched evaluator, one torch thread), after a
   warm-up search, timed in a fresh subprocess; the figure is the sum of the
   searches' wall-clock over the sum of their computed predictions (and beside
   it the same in the process's CPU time, which another load on a shared
   machine moves less).
   ``--baseline REV`` runs the same protocol with git revision REV (checked out
   into a temporary ``git worktree``, imported ahead of the installed package,
   as ``bench_simulator.py`` does), alternating with this code ``--repeat``
   times (each side's best run counts), and prints this / baseline. The checks
   (the script exits 1 if one fails): every pile's plan has the baseline's
   decisions (dig poses within 1e-6, actions within 1e-5), and the ratio is at
   most 0.5 (the goal of the engine-speed issue). Where REV ships other weights
   (a world-model change), a third run times this code with REV's weights: the
   decisions check is on that run (the code plans as REV did with REV's model,
   cutting REV's windows where REV places them elsewhere),
   its ratio is printed as the code's part, and the line says how many piles'
   plans this model changes.
2. For ``--pile``, in this process with timers on the functions that do the
   work: the share of a search's time in φ, ψ's encoder, ψ's descent, the
   write-back and repose correction, listup, cutouts, the V-turn look-up and
   hashing. Check: the search's first decision is the one the serial evaluator
   (one prediction at a time, the paper's way) makes at the same pile.
3. For each ``--job`` (a ``job.json`` that ``wlplan run`` wrote): the workers'
   busy seconds. They count only evaluation and expansion calls, so the busiest
   worker's is what the job graph would take with a driver and a Ray that cost
   nothing: a floor no scheduling change can go below on that machine. And the
   job's ideal: its computed predictions (``computed_this_run``) × section 1's ms
   per computed prediction / its workers, with the job graph's ratio to it (the
   engine-speed issue's study goal: ≤ 1.3). Both figures must come from one
   machine and day; the line says when the job.json names another machine.
4. With ``--own PILES`` beside ``--job``: the job's own work on those piles (its
   ``job.toml`` beside the job.json, every sweep cut to them), planned in one fresh
   process (``wlplan run --workers 0``, one torch thread, a scratch folder), as ms of
   that process's CPU over the job graph per computed prediction, and its ratio to
   section 1's figure: what the job's mix of searches (depths, closed loop, the
   state cache) costs per prediction in one process, against the tree searches of
   section 1. Run ``--repeat`` times, taking turns with section 1's runs (the best
   of each counts). Printed beside the job's ideal, not in it.

``--json PATH`` writes section 1's figures (ms per computed prediction, the
machine, the date): the in-process figure ``wlplan report`` compares a job's
graph with (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import time
from contextlib import nullcontext
from pathlib import Path

from _baseline import add_arguments, baseline_path, baseline_weights, run_protocol
from _machine import machine_line

GOAL = 0.5  # this / baseline ms per computed prediction (the engine-speed issue)

# Section 1's protocol, run in a fresh process by this code and by the baseline's
# (stdin: the piles, depth and horizon; stdout: per pile its time, counts and plan).
# It uses only what every revision has: plan, run, BatchedEvaluator, load_model.
_TIMER = r'''
import json, sys, time
import torch
from wlplan.engine.evaluators import BatchedEvaluator, run
from wlplan.engine.loaders import load_model
from wlplan.engine.search import plan
from wlplan.models.candidates import Settings
from wlplan.models.pile import reference_pile
from wlplan.models.vturn_table import VTurnTable
import wlplan.models.window as W
spec = json.load(sys.stdin)
torch.set_num_threads(1)
if spec.get("windows"):  # the windows another revision's weights were trained on
    import wlplan.engine.evaluators, wlplan.models.neural  # noqa: F401 - their users
    for key in ("PHI_WINDOW", "PSI_WINDOW"):
        old = getattr(W, key)
        new = W.WindowSpec(*spec["windows"][key])
        for mod in [m for name, m in sys.modules.items() if name.startswith("wlplan")]:
            if getattr(mod, key, None) is old:
                setattr(mod, key, new)
        for fn in (W.cutout, W.cutouts, W.replace, W.replace_heights, W.footprint):
            fn.__defaults__ = tuple(new if d is old else d for d in fn.__defaults__)
if spec.get("weights"):  # another weights folder through this revision's code
    from wlplan.models.neural import NeuralWorldModel
    model = NeuralWorldModel.load(spec["weights"])
else:
    model = load_model("neural")
windows = {k: [getattr(W, k).n, getattr(W, k).side, getattr(W, k).back]
           for k in ("PHI_WINDOW", "PSI_WINDOW")}
table = VTurnTable.open_or_build(progress=False)
def search(seed, horizon):
    ev = BatchedEvaluator(model, table)
    hf = reference_pile(seed)
    t0, c0 = time.perf_counter(), time.process_time()
    res = run(plan(hf, strategy="tree", depth=min(spec["depth"], horizon), horizon=horizon,
                   settings=Settings()), ev)
    return time.perf_counter() - t0, time.process_time() - c0, ev.counters, res
search(spec["piles"][0], 2)  # warm-up: Numba's cached kernels, torch's first calls
out = {"model": model.identity, "windows": windows, "piles": []}
for seed in spec["piles"]:
    wall, cpu, c, res = search(seed, spec["horizon"])
    cycles = [[*map(float, k.pose), *map(float, k.a_load), *map(float, k.load),
               *map(float, k.vturn), float(k.q)] for k in res.cycles]
    out["piles"].append({"seed": seed, "wall_s": wall, "cpu_s": cpu, "computed": c.computed,
                         "requested": c.requested, "cycles": cycles})
json.dump(out, sys.stdout)
'''

# Section 4's protocol, in a fresh process (stdin: the job as a dict, cut to the piles)
_OWN = r'''
import json, sys, tempfile
from pathlib import Path
import torch
torch.set_num_threads(1)
from wlplan.engine.job import parse_job
from wlplan.engine.records import JobSummary
from wlplan.engine.runner import run_job
job = parse_job(json.load(sys.stdin), name="own")
with tempfile.TemporaryDirectory() as tmp:
    run_job(job, Path(tmp) / "out", workers=0, progress=False)
    path = Path(tmp) / "out" / "job.json"
    s = JobSummary.from_json(json.loads(path.read_text()), path)
json.dump({"graph_s": s.wall_clock_s, "cpu_s": s.driver_cpu_s,
           "computed": s.computed_this_run.predictions, "searches": len(s.searches)},
          sys.stdout)
'''


def _own_job(path: Path, piles: list[int]) -> dict | str:
    """Section 4's job for one job.json: its job.toml with every sweep cut to ``piles``,
    as a dict for parse_job; or why there is none."""
    import tomllib

    toml = path.parent / "job.toml"
    if not toml.is_file():
        return f"{path}: no job.toml beside it, so its own work is not timed"
    data = tomllib.loads(toml.read_text())
    sweeps = []
    for sw in data.get("sweep", [{}]):
        kept = [p for p in sw.get("piles", data.get("piles", [])) if p in piles]
        if kept:
            sweeps.append({**sw, "piles": kept})
    if not sweeps:
        return f"{path}: no sweep plans piles {_spans(piles)}"
    return {**data, "sweep": sweeps}


def _own_line(runs: list[dict], piles: list[int], ms: float) -> str:
    """Section 4's line: the best of ``runs`` (_OWN's answers), against ``ms``."""
    best = min(runs, key=lambda r: r["cpu_s"] / max(r["computed"], 1))
    own = best["cpu_s"] / max(best["computed"], 1) * 1e3
    return (f"    its own work on piles {_spans(piles)} in one process ({best['searches']} "
            f"searches, best of {len(runs)}, alternating with section 1's runs): "
            f"{best['computed']} computed predictions, job graph {best['graph_s']:.1f} s, "
            f"{own:.3f} CPU-ms each = x{own / ms:.2f} of section 1's figure")


# (module, attribute, label): the functions timed, by the name their callers look
# them up under (two names for one label: the paths a part takes); a part nested in
# another is indented
PARTS = [
    ("wlplan.models.networks", "Phi.delta", "phi (network)"),
    ("wlplan.models.neural", "NeuralWorldModel._encode", "psi encoder"),
    ("wlplan.models.neural", "optimal_action", "psi descent (<= 30 steps)"),  # torch loop
    ("wlplan.models.optimal_action", "_descent_kernel", "psi descent (<= 30 steps)"),  # compiled
    ("wlplan.models.neural", "_write_back", "write-back + repose correction"),
    ("wlplan.models.neural", "relax", "  of which repose"),
    ("wlplan.workers.evaluation", "listup", "listup"),
    ("wlplan.models.neural", "cutouts", "cutouts"),
    ("wlplan.models.vturn_table", "VTurnTable.lookup", "V-turn look-up"),
    ("wlplan.models.neural", "balance_removal", "mass balance"),
    ("wlplan.engine.evaluators", "state_hash", "state hashes (XXH3-128)"),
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


def _job_floor(path: Path, ms: float) -> str:
    """A job's floors: its workers' busy seconds, and its job graph against the ideal of
    its computed predictions at ``ms`` (this run's in-process figure) split evenly over
    its workers."""
    from wlplan.engine.records import JobSummary, Machine

    s = JobSummary.from_json(json.loads(path.read_text()), path)
    busy = [w.busy_s for w in s.workers]
    graph = s.wall_clock_s
    if not busy:
        return f"{path}: no workers recorded (an in-process or fully reused run)"
    comp = s.computed_this_run.predictions if s.computed_this_run else 0
    per = sum(busy) / comp * 1e3 if comp else float("nan")
    ideal = comp * ms / 1e3 / len(busy)
    here = Machine.here()
    same = (s.machine.cpu, s.machine.cores) == (here.cpu, here.cores)
    return (f"{path}: job graph {graph:.1f} s, {len(busy)} worker(s) busy "
            f"{', '.join(f'{b:.1f}' for b in busy)} s ({sum(busy) / len(busy) / graph:.0%} of "
            f"the graph); floor (busiest worker, no overhead) {max(busy):.1f} s; "
            f"{per:.3f} core-ms per computed prediction\n    ideal = {comp} computed x "
            f"{ms:.3f} ms / {len(busy)} workers = {ideal:.1f} s; job graph / ideal = "
            f"{graph / ideal:.2f} (goal <= 1.3)"
            + ("" if same else f" [the job ran on {s.machine.cpu}, {s.machine.cores} cores: "
                               "compare figures of one machine and day]"))


def run_timer(spec: dict, *, pythonpath: str | None = None) -> dict:
    """Section 1's protocol in a fresh process; ``pythonpath`` puts another ``wlplan`` first."""
    return run_protocol(_TIMER, spec, pythonpath=pythonpath)


def ms_per_prediction(run: dict, clock: str = "wall_s") -> float:
    """The searches' summed wall-clock (or ``cpu_s``: the process's CPU time) over their
    summed computed predictions, ms."""
    piles = run["piles"]
    return sum(p[clock] for p in piles) / max(sum(p["computed"] for p in piles), 1) * 1e3


def compare_plans(a: dict, b: dict) -> tuple[bool, str]:
    """Whether two runs made the same decisions on every pile (dig poses within 1e-6,
    actions within 1e-5), and how far their numbers lie apart."""
    import numpy as np

    same, bits, da, dq = True, True, 0.0, 0.0
    for pa, pb in zip(a["piles"], b["piles"], strict=True):
        x, y = np.array(pa["cycles"]).reshape(-1, 15), np.array(pb["cycles"]).reshape(-1, 15)
        if x.shape != y.shape:
            same = bits = False
            continue
        bits = bits and bool(np.array_equal(x, y))
        same = (same and bool(np.allclose(x[:, :3], y[:, :3], rtol=0, atol=1e-6))
                and bool(np.allclose(x[:, 3:7], y[:, 3:7], rtol=0, atol=1e-5)))
        da = max(da, float(np.abs(x[:, 3:7] - y[:, 3:7]).max(initial=0.0)))
        dq = max(dq, float((np.abs(x[:, 14] - y[:, 14]) / np.abs(y[:, 14])).max(initial=0.0)))
    return same, (f"bit for bit: {bits}; largest action difference {da:.1e}, "
                  f"largest relative Q difference {dq:.1e}")


def _parse_piles(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(v) for v in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--piles", type=_parse_piles, default=list(range(10)),
                    help="reference pile seeds timed in section 1: 0-9 or 0,3,5")
    ap.add_argument("--pile", type=int, default=3, help="the pile profiled in section 2")
    ap.add_argument("--depth", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=15)
    add_arguments(ap, what="the same searches")
    ap.add_argument("--json", type=Path, default=None, help="write section 1's figures here")
    ap.add_argument("--job", type=Path, nargs="*", default=[],
                    help="job.json files written by `wlplan run`")
    ap.add_argument("--own", type=_parse_piles, default=None,
                    help="with --job: time the job's own work on these piles in one process")
    ap.add_argument("--quick", action="store_true", help="pile 0, d = 1, N = 2: a smoke test")
    args = ap.parse_args(argv)
    if args.own and not args.job:
        ap.error("--own times a job's own work: give the job's job.json with --job")
    if args.quick:
        args.piles, args.pile, args.depth, args.horizon = [0], 0, 1, 2

    import torch
    from wlplan.engine.loaders import load_model

    torch.set_num_threads(1)
    model = load_model("neural")
    print(machine_line(f"torch 1 thread; world model {model.identity}"))
    spec = {"piles": args.piles, "depth": args.depth, "horizon": args.horizon}
    ok = True
    own_jobs = {path: _own_job(path, args.own) for path in args.job} if args.own else {}
    own_runs = {path: [] for path, j in own_jobs.items() if isinstance(j, dict)}
    with baseline_path(args.baseline) if args.baseline else nullcontext() as base_path:
        runs, base_runs, cross_runs = [], [], []
        for _ in range(args.repeat):
            runs.append(run_timer(spec))
            for path in own_runs:  # section 4, taking turns with section 1
                own_runs[path].append(run_protocol(_OWN, own_jobs[path]))
            if base_path:
                base_runs.append(run_timer(spec, pythonpath=base_path))
                if base_runs[-1]["model"] != model.identity:
                    # REV's weights through this code, cutting the windows REV cuts
                    weights = str(baseline_weights(base_path))
                    cross_runs.append(run_timer({**spec, "weights": weights,
                                                 "windows": base_runs[-1]["windows"]}))
    mine = min(runs, key=ms_per_prediction)
    ms = ms_per_prediction(mine)
    computed = sum(p["computed"] for p in mine["piles"])
    print(f"piles {_spans(args.piles)}, tree d={args.depth}, N={args.horizon}, in-process, one "
          f"core: {sum(p['wall_s'] for p in mine['piles']):.2f} s, {computed} computed "
          f"predictions, {ms:.3f} ms each, {ms_per_prediction(mine, 'cpu_s'):.3f} CPU-ms "
          f"(best of {args.repeat})")
    if base_runs:
        base = min(base_runs, key=ms_per_prediction)
        ratio = ms / ms_per_prediction(base)
        same, how = compare_plans(mine, base)
        bcomp = sum(p["computed"] for p in base["piles"])
        cpu = ms_per_prediction(mine, "cpu_s") / ms_per_prediction(base, "cpu_s")
        print(f"baseline {args.baseline}: {ms_per_prediction(base):.3f} ms per computed "
              f"prediction, {ms_per_prediction(base, 'cpu_s'):.3f} CPU-ms ({bcomp} computed); "
              f"this / baseline = {ratio:.2f} (CPU time {cpu:.2f}; goal <= {GOAL})")
        if cross_runs:
            cross = min(cross_runs, key=ms_per_prediction)
            changed = sum(not compare_plans({"piles": [a]}, {"piles": [b]})[0]
                          for a, b in zip(mine["piles"], base["piles"], strict=True))
            print(f"the baseline's weights ({base['model']}) through this code: "
                  f"{ms_per_prediction(cross):.3f} ms per computed prediction, this code / "
                  f"baseline = {ms_per_prediction(cross) / ms_per_prediction(base):.2f}; "
                  f"this model changes the plans of {changed} of {len(mine['piles'])} piles")
            same, how = compare_plans(cross, base)
            print(f"check: with the baseline's weights every plan has the baseline's decisions "
                  f"(poses 1e-6, actions 1e-5; {how}): {same}")
        else:
            print(f"check: every plan has the baseline's decisions (poses 1e-6, actions 1e-5; "
                  f"{how}): {same}")
        print(f"check: this / baseline <= {GOAL}: {ratio <= GOAL}")
        ok = same and ratio <= GOAL
    if args.json:
        from wlplan.engine.records import Machine

        args.json.write_text(json.dumps({
            "ms_per_computed_prediction": ms, "computed": computed, "piles": args.piles,
            "depth": args.depth, "horizon": args.horizon, "model": mine["model"],
            "machine": Machine.here().to_json(), "date": time.strftime("%Y-%m-%d"),
        }, indent=1))
    ok = _profile(model, args) and ok
    for path in args.job:
        print(_job_floor(path, ms))
        if path in own_runs:
            print(_own_line(own_runs[path], args.own, ms))
        elif path in own_jobs:
            print(own_jobs[path])
    return 0 if ok else 1


def _profile(model, args) -> bool:
    """Section 2 on ``args.pile``; whether its first decision is the serial evaluator's."""
    from wlplan.engine.evaluators import BatchedEvaluator, run
    from wlplan.engine.search import plan
    from wlplan.models.candidates import Settings
    from wlplan.models.pile import reference_pile
    from wlplan.models.vturn_table import VTurnTable

    table = VTurnTable.open_or_build(progress=False)
    hf = reference_pile(args.pile)

    def search():
        ev = BatchedEvaluator(model, table)
        t0 = time.perf_counter()
        res = run(plan(hf, strategy="tree", depth=args.depth, horizon=args.horizon,
                       settings=Settings()), ev)
        return res, time.perf_counter() - t0

    result, _ = search()  # also the warm-up
    with _Timers() as timers:
        _, wall = search()
    print(f"pile {args.pile}, where the time goes (a run with timers: {wall:.2f} s)")
    for label, seconds in timers.seconds.items():
        print(f"    {label:<38} {seconds:7.2f} s {100 * seconds / wall:5.1f} %")
    nets = sum(timers.seconds[k] for k in NETWORKS)
    print(f"    {'networks (phi, psi encoder, descent)':<38} {nets:7.2f} s "
          f"{100 * nets / wall:5.1f} %")
    serial = _first_decision_agrees(hf, model, table, args, result.cycles[0])
    print(f"check: the first decision equals the serial evaluator's: {serial}")
    return serial


def _spans(piles: list[int]) -> str:
    if piles == list(range(piles[0], piles[-1] + 1)) and len(piles) > 1:
        return f"{piles[0]}-{piles[-1]}"
    return ",".join(map(str, piles))


if __name__ == "__main__":
    raise SystemExit(main())
