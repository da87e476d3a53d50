"""Serial search vs the distributed engine, side by side in one run (docs/benchmarks.md).

    python benchmarks/bench_engine.py [--quick] [--model neural|oracle] [--repeat K]

(a) pile 0, tree d = 4, N = 15: the serial evaluator (the paper's way) against
    the engine with 1 and 2 Ray workers, same job, same machine, one run.
(b) the engine on 10 piles × d ∈ {1, 2, 4, 8}, N = 15, as one job graph, with
    1 and 2 workers; the serial time estimated from (a)'s per-prediction cost. Its
    core-ms per computed prediction (the workers' busy seconds, and the job graph
    × the workers) against the in-process figure of the same searches (each alone,
    one after another, with the batched evaluator in a fresh process on one core,
    as bench_floor.py times its searches), and against the same split over two such
    processes at once, one per core (what the machine itself charges for two busy
    cores); and 1 → 2 workers' speed-up of the job graph, each beside the
    engine-speed issue's goal (printed, not enforced: ≤ ×1.25, ≥ ×1.7), beside the
    bound the workers' own CPU sets on the latter (2 × one worker's CPU seconds / two
    workers', for the same predictions: what two cores give with both busy all
    along). ``--repeat K`` runs (b) K times, 1 and 2 workers and the in-process runs
    alternating, and reports each pair's speed-up and the medians: this machine's
    speed moves by more than these ratios' margins within minutes.
Reports wall-clock (end to end, including starting Ray and the workers, and the
job graph alone), predictions per second, cache hit rate and peak memory: the
largest proportional set size (PSS) of the driver and every process under it
(Ray's raylet, GCS, object store and workers), read whenever their RSS (checked each
second) has grown by 2 % since the last read (``_PeakMemory``). PSS splits
shared pages between the processes that map them (a sum of per-process RSS would count
the object store and torch's libraries once per process). ``--quick`` shrinks both to a
smoke test (N = 2, two piles, (a) with 2 workers only, one Ray for all configurations) so
the test suite can run this script.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

from _machine import machine_line

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def _serial(model, table, horizon: int, depth: int) -> tuple[float, int, list[tuple]]:
    """Seconds, requested predictions and the plan of (a) run by the serial evaluator."""
    from wlplan.engine.evaluators import SerialEvaluator, run
    from wlplan.engine.search import plan
    from wlplan.models.pile import reference_pile

    ev = SerialEvaluator(model, table)
    t0 = time.perf_counter()
    result = run(plan(reference_pile(0), strategy="tree", depth=depth, horizon=horizon), ev)
    return time.perf_counter() - t0, ev.counters.requested, _plan_of(result.cycles)


def _plan_of(cycles) -> list[tuple]:
    """[(x m, y m, θ rad, a_load ×4, Q)] per cycle, from planned cycles (engine.search.Cycle)
    or recorded ones (engine.records.CycleRecord)."""
    out = []
    for c in cycles:
        pose = c.dig_pose.rad() if hasattr(c, "dig_pose") else tuple(map(float, c.pose))
        out.append((*pose, *map(float, c.a_load), float(c.q)))
    return out


def _same_plan(a: list[tuple], b: list[tuple]) -> bool:
    """Same decisions: every dig pose within 1e-6, every cycle's Q within 1e-6 relative and
    every action within 1e-3. Float32 ψ rows differ in the last bits with the batch they
    are computed in, and where the cost is flat along an action component the descent's
    30 steps carry that into the action (pile 0, d = 4: one component 3e-4 apart at a Q
    equal to 1e-7), not into what the action is worth."""
    import numpy as np

    if len(a) != len(b):
        return False
    a, b = np.array(a), np.array(b)
    return bool(np.allclose(a[:, :3], b[:, :3], rtol=0, atol=1e-6)
                and np.allclose(a[:, 3:7], b[:, 3:7], rtol=0, atol=1e-3)
                and np.allclose(a[:, 7], b[:, 7], rtol=1e-6, atol=0))


def _same_plans(a: dict, b: dict) -> bool:
    """The same searches, each with the same decisions (:func:`_same_plan`)."""
    return a.keys() == b.keys() and all(_same_plan(a[k], b[k]) for k in a)


def _descendants(root: int) -> list[int]:
    """``root`` and every process below it (embedded Ray's raylet, GCS, object store and
    workers are all children of the driver)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
        except (OSError, IndexError, ValueError):
            pass
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


def _pss_mb(pids) -> dict[str, float]:
    """Proportional set size per process name over ``pids``, MB: shared pages (the object
    store, torch's libraries) are split between the processes mapping them, not counted
    twice."""
    out: dict[str, float] = {}
    for pid in pids:
        try:
            name = Path(f"/proc/{pid}/comm").read_text().strip()
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    out[name] = out.get(name, 0.0) + int(line.split()[1]) / 1024
                    break
        except OSError:
            pass
    return out


def _rss_mb(pids) -> float:
    """Resident set size summed over ``pids``, MB, from ``statm`` (the kernel's counters:
    no page-table walk); shared pages count once per process mapping them."""
    total = 0
    for pid in pids:
        try:
            total += int(Path(f"/proc/{pid}/statm").read_text().split()[1])
        except (OSError, IndexError, ValueError):
            pass
    return total * _PAGE / 2**20


_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


class _PeakMemory(threading.Thread):
    """The peak PSS of this process tree; ``peak`` is the largest sum seen and
    ``at_peak`` its split by process name.

    Reading a large process's ``smaps_rollup`` walks its page tables (~0.1 s a sample
    of the tree, on the workers' cores, holding each worker's memory map lock while it
    reads), so the tree's RSS, which the kernel keeps as counters, is read each second
    and the PSS only when that RSS has grown by 2 % since the last PSS read: the PSS
    peak comes with an RSS high. The tree is listed again every 5 s. ``cpu_s`` is the
    sampler's own CPU, which ``job.json``'s ``driver_cpu_s`` counts, for the
    coordinator's figure to leave out."""

    def __init__(self):
        super().__init__(daemon=True)
        self.peak, self.at_peak, self._done = 0.0, {}, threading.Event()
        self.cpu_s = 0.0

    def run(self):
        pids, listed, read_at = [], float("-inf"), 0.0
        while True:
            t0 = time.thread_time()
            if time.monotonic() - listed >= 5.0:
                pids, listed = _descendants(os.getpid()), time.monotonic()
            rss = _rss_mb(pids)
            if rss > read_at * 1.02:
                read_at = rss
                sample = _pss_mb(pids)
                if sum(sample.values()) > self.peak:
                    self.peak, self.at_peak = sum(sample.values()), sample
            self.cpu_s += time.thread_time() - t0
            if self._done.wait(1.0):
                break

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self._done.set()
        self.join()


def _engine(job_dict, model, workers: int, out: Path, *, own_ray: bool = True) -> dict:
    """One configuration's run; ``own_ray``: it pays for starting its own Ray (as a user's
    job does), else it runs on the Ray already up."""
    import json

    import ray
    from wlplan.engine.job import parse_job
    from wlplan.engine.runner import run_job

    if own_ray and ray.is_initialized():
        ray.shutdown()
    t0 = time.perf_counter()
    with _PeakMemory() as mem:
        recs = run_job(parse_job(job_dict), out, workers=workers, model=model, progress=False,
                       reuse=False)  # each configuration computes its own searches
    wall = time.perf_counter() - t0
    summary = json.loads((out / "job.json").read_text())
    req = sum(r.predictions.requested for r in recs.values())
    comp = sum(r.predictions.computed for r in recs.values())
    busy = max(w["busy_s"] for w in summary["workers"])
    plans = {label: _plan_of(r.cycles) for label, r in recs.items()}
    return {"wall": wall, "graph": summary["wall_clock_s"], "requested": req, "computed": comp,
            "searches": len(recs), "mem_mb": mem.peak, "mem_split": mem.at_peak,
            "hit_rate": 1 - comp / max(req, 1), "busy": busy, "plans": plans,
            "busy_all": sum(w["busy_s"] for w in summary["workers"]),
            "cpu_all": sum(w.get("cpu_s", 0.0) for w in summary["workers"]),
            "driver_cpu": summary.get("driver_cpu_s") or 0.0, "sampler_cpu": mem.cpu_s}


def _in_process_child(spec: dict) -> dict:
    """In a fresh process (``--_in-process``): ``spec``'s searches (``piles`` × ``depths``,
    tree, N = ``horizon``) one after another, each alone with the batched evaluator and
    one torch thread, after a warm-up search, pinned to ``core`` where given. Returns
    their summed wall-clock and CPU seconds and computed predictions."""
    if spec.get("core") is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {spec["core"]})
    import cv2
    import numpy as np
    import torch
    from wlplan.engine.evaluators import BatchedEvaluator, run
    from wlplan.engine.loaders import load_model
    from wlplan.engine.search import plan
    from wlplan.models.pile import reference_pile
    from wlplan.models.vturn_table import VTurnTable
    from wlplan.models.world_model import OracleWorldModel

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    model = (OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))
             if spec["model"] == "oracle" else load_model("neural"))
    table = VTurnTable.open_or_build(progress=False)
    # warms up Numba's kernels and torch
    run(plan(reference_pile(spec["piles"][0]), strategy="tree", depth=1, horizon=2),
        BatchedEvaluator(model, table))
    wall = cpu = 0.0
    computed = 0
    for p in spec["piles"]:
        hf = reference_pile(p)
        for d in spec["depths"]:
            ev = BatchedEvaluator(model, table)
            t0, c0 = time.perf_counter(), time.process_time()
            run(plan(hf, strategy="tree", depth=d, horizon=spec["horizon"]), ev)
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            computed += ev.counters.computed
    return {"wall_s": wall, "cpu_s": cpu, "computed": computed}


def _in_process(model: str, piles: list[int], depths: list[int], horizon: int,
                cores: int) -> dict:
    """The searches of ``piles`` × ``depths`` in fresh processes (:func:`_in_process_child`):
    one process on one core (``cores`` = 1), or the piles split over two processes at
    once, one per core (``cores`` = 2, every other pile each). Returns summed ``wall_s``
    (core-seconds), ``cpu_s`` and ``computed``."""
    import json
    import subprocess
    import sys

    parts = [piles] if cores == 1 else [piles[0::2], piles[1::2]]
    procs = [subprocess.Popen(
        [sys.executable, __file__, "--_in-process", json.dumps(
            {"model": model, "piles": part, "depths": depths, "horizon": horizon,
             "core": k if cores > 1 else None})],
        stdout=subprocess.PIPE, text=True) for k, part in enumerate(parts) if part]
    out = {"wall_s": 0.0, "cpu_s": 0.0, "computed": 0}
    outputs = [proc.communicate()[0] for proc in procs]  # both end before either is read
    for proc, stdout in zip(procs, outputs, strict=True):
        if proc.returncode != 0:
            raise RuntimeError(f"the in-process timing exited {proc.returncode}")
        got = json.loads(stdout.strip().splitlines()[-1])
        for k in out:
            out[k] += got[k]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny smoke-test budget")
    ap.add_argument("--model", choices=("neural", "oracle"), default="neural")
    ap.add_argument("--repeat", type=int, default=1, metavar="K",
                    help="run (b) K times, 1 and 2 workers alternating; medians are reported")
    ap.add_argument("--serial-from", nargs=2, type=float, metavar=("SECONDS", "PREDICTIONS"),
                    help="reuse a serial measurement of (a) instead of timing it again")
    ap.add_argument("--_in-process", dest="in_process", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.in_process:  # a child of _in_process
        import json

        print(json.dumps(_in_process_child(json.loads(args.in_process))))
        return 0
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, got {args.repeat}")

    import numpy as np
    from wlplan.engine.loaders import load_model
    from wlplan.models.vturn_table import VTurnTable
    from wlplan.models.world_model import OracleWorldModel

    model = (OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))
             if args.model == "oracle" else load_model("neural"))
    table = VTurnTable.open_or_build(progress=False)
    horizon, depth = (2, 2) if args.quick else (15, 4)
    piles = [0, 1] if args.quick else list(range(10))
    depths = [1, 2] if args.quick else [1, 2, 4, 8]
    print(machine_line(f"world model {model.identity}"))

    if args.serial_from:
        t_serial, n_serial = args.serial_from[0], int(args.serial_from[1])
        serial_plan = None
        print("    (serial figure given with --serial-from, not re-timed)")
    else:
        t_serial, n_serial, serial_plan = _serial(model, table, horizon, depth)
    wrong = []  # correctness: the engine must make the serial search's decisions
    core_ms = {}  # workers -> (workers' busy, job graph x workers) ms per computed prediction
    plans_a = {}
    per_pred = t_serial / max(n_serial, 1)
    print(f"(a) pile 0, tree d={depth}, N={horizon}")
    print(f"    serial evaluator: {t_serial:8.2f} s  {n_serial} predictions "
          f"({per_pred * 1e3:.2f} ms each)")
    job_a = {"model": args.model, "horizon": horizon,
             "sweep": [{"piles": [0], "strategies": ["tree"], "depths": [depth]}]}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (2,) if args.quick else (1, 2):
            r = _engine(job_a, model, workers, Path(tmp) / f"a{workers}", own_ray=not args.quick)
            print(f"    engine, {workers} worker(s): {r['wall']:8.2f} s end to end (job graph "
                  f"{r['graph']:.2f} s, busiest worker {r['busy']:.2f} s)  requested "
                  f"{r['requested']}, computed {r['computed']} (hit rate "
                  f"{r['hit_rate']:.0%})  speed-up x{t_serial / r['wall']:.1f} end to end, "
                  f"x{t_serial / r['graph']:.1f} job graph")
            (plan_a,) = r["plans"].values()
            plans_a[workers] = plan_a
            if serial_plan is not None and not _same_plan(plan_a, serial_plan):
                wrong.append(f"(a) {workers} worker(s): plan differs from the serial one")
            if serial_plan is not None and r["requested"] != n_serial:
                # Not a check: Φ's and ψ's encoder's float32 numbers depend on the batch
                # they run in (oneDNN's and MKL's kernels choose by batch size; φ rows
                # differ by ~5e-7 m between a batch of one and of 17), and a child cell
                # that lands on listup's 5 cm edge threshold moves the edge and with it
                # a candidate. The serial evaluator runs every call at batch one, so its
                # count may differ from any batched one's by a few; the plans must not.
                print(f"    (a) {workers} worker(s): {r['requested']} requested predictions "
                      f"against the serial {n_serial}, the same plan: a float32 height at "
                      "listup's 5 cm threshold, rounded with the batch size")
        job_b = {"model": args.model, "horizon": horizon,
                 "sweep": [{"piles": piles, "strategies": ["tree"], "depths": depths}]}
        print(f"(b) {len(piles)} piles x d in {depths}, N={horizon}: one job graph")
        plans_b, graphs, cpus = {}, {1: [], 2: []}, {1: [], 2: []}
        alone, pair = [], []  # in-process ms per computed prediction: one core, two at once
        two_cores = (os.cpu_count() or 1) >= 2 and hasattr(os, "sched_setaffinity")
        for k, workers in ((k, w) for k in range(args.repeat) for w in (1, 2, 0)):
            if workers == 0:  # the same searches in process, after each pair of runs
                for cores, into in ((1, alone), (2, pair)) if two_cores else ((1, alone),):
                    ip = _in_process(args.model, piles, depths, horizon, cores)
                    into.append(ip["wall_s"] / max(ip["computed"], 1) * 1e3)
                    where = ("on one core" if cores == 1 else
                             "two processes at once (one per core, every other pile each)")
                    print(f"    in process, the same searches one by one, {where}"
                          f": {ip['wall_s']:.1f} core-s, CPU {ip['cpu_s']:.1f} s, computed "
                          f"{ip['computed']} ({into[-1]:.3f} ms each)")
                continue
            r = _engine(job_b, model, workers, Path(tmp) / f"b{workers}-{k}",
                        own_ray=not args.quick)
            if workers in plans_b and not _same_plans(plans_b[workers], r["plans"]):
                wrong.append(f"(b) {workers} worker(s): run {k + 1} planned unlike run 1")
            plans_b.setdefault(workers, r["plans"])
            graphs[workers].append(r["graph"])
            cpus[workers].append(r["cpu_all"])
            core_ms.setdefault(workers, []).append(
                (r["busy_all"] / max(r["computed"], 1) * 1e3,
                 r["graph"] * workers / max(r["computed"], 1) * 1e3))
            est = r["requested"] * per_pred
            run = f" (run {k + 1} of {args.repeat})" if args.repeat > 1 else ""
            print(f"    engine, {workers} worker(s){run}: {r['wall']:8.2f} s end to end (job graph "
                  f"{r['graph']:.1f} s)  {r['searches']} "
                  f"searches, requested {r['requested']}, computed {r['computed']} "
                  f"(hit rate {r['hit_rate']:.0%}), {r['requested'] / r['wall']:.0f} "
                  f"requested predictions/s, peak memory (PSS) {r['mem_mb']:.0f} MB; serial "
                  f"estimate {est:.0f} s (x{est / r['wall']:.0f})")
            n_cores = os.cpu_count() or 1
            used = r["cpu_all"] + r["driver_cpu"]
            print(f"        CPU over the job graph: workers evaluating {r['cpu_all']:.1f} s "
                  f"({r['cpu_all'] / (r['graph'] * workers):.0%} of each worker's wall-clock, "
                  f"busy {r['busy_all'] / (r['graph'] * workers):.0%}), the coordinator "
                  f"{max(r['driver_cpu'] - r['sampler_cpu'], 0.0):.1f} s and this benchmark's "
                  f"memory sampler {r['sampler_cpu']:.1f} s (over the whole run, in the "
                  f"coordinator's process); of the machine's {n_cores} cores x "
                  f"{r['graph']:.1f} s, {1 - used / (n_cores * r['graph']):.0%} went to neither "
                  "(Ray's per-call work, the workers' digests, raylet, idle)")
            split = sorted(r["mem_split"].items(), key=lambda kv: -kv[1])
            print("        memory at peak, MB: " + ", ".join(f"{k} {v:.0f}" for k, v in split))
        # Each run's engine figure against the in-process one timed right after it: the
        # machine's speed drifts by more than these ratios' margins between runs.
        busy2 = statistics.median(b for b, _ in core_ms[2])
        graph2 = statistics.median(g for _, g in core_ms[2])
        ms = statistics.median(alone)
        r_busy = [b / a for (b, _), a in zip(core_ms[2], alone, strict=True)]
        r_graph = [g / a for (_, g), a in zip(core_ms[2], alone, strict=True)]
        of = (f" (medians of {args.repeat} runs; each run's busy ratio: "
              + ", ".join(f"x{x:.2f}" for x in r_busy) + ")") if args.repeat > 1 else ""
        print(f"    core-ms per computed prediction, 2 workers: {busy2:.3f} busy, "
              f"{graph2:.3f} job graph x 2 cores; in process, the same searches one by one "
              f"on one core {ms:.3f}: x{statistics.median(r_busy):.2f} busy, "
              f"x{statistics.median(r_graph):.2f} job graph{of} (goal <= x1.25)")
        if pair:
            ms2 = statistics.median(pair)
            r_pair = [b / a for (b, _), a in zip(core_ms[2], pair, strict=True)]
            print(f"        in process on both cores at once {ms2:.3f} (x"
                  f"{statistics.median(q / a for q, a in zip(pair, alone, strict=True)):.2f} "
                  "of one core's: the machine's own cost of two busy cores); the engine's "
                  f"busy figure x{statistics.median(r_pair):.2f} of it")
        ratios = [one / two for one, two in zip(graphs[1], graphs[2], strict=True)]
        each = (" (each run's pair: " + ", ".join(f"x{x:.2f}" for x in ratios) + ")"
                if args.repeat > 1 else "")
        print(f"    1 -> 2 workers: job graph x{statistics.median(ratios):.2f}{each} "
              "(goal >= x1.7)")
        # The same predictions' CPU with two workers against one: with both busy all along,
        # two cores give at most 2 x one's CPU / two's (the rest is idle and Ray's time).
        bound = [2 * one / two for one, two in zip(cpus[1], cpus[2], strict=True)]
        print("    the workers' CPU for the same predictions, 1 / 2 workers: "
              + ", ".join(f"{one:.1f} / {two:.1f} s" for one, two in
                          zip(cpus[1], cpus[2], strict=True))
              + f": with both busy, 2 cores give at most x{statistics.median(bound):.2f}"
              + (" (each pair: " + ", ".join(f"x{b:.2f}" for b in bound) + ")"
                 if args.repeat > 1 else ""))
        if not _same_plans(plans_b[1], plans_b[2]):
            wrong.append("(b): 1 and 2 workers planned differently")
    if serial_plan is None:
        # no serial plan to hold (a) against; the two engine runs still must agree
        if len(plans_a) > 1 and not _same_plan(plans_a[1], plans_a[2]):
            wrong.append("(a): 1 and 2 workers planned differently")
        what = ("check: (a) not checked against the serial search (--serial-from gives no serial "
                "plan), 1 vs 2 workers agree in (a) and (b)")
    else:
        what = "check: every engine plan equals the serial plan (a) and 1 vs 2 workers (b)"
    if wrong:
        print("FAILED: " + "; ".join(wrong))
        return 1
    print(f"{what}, poses within 1e-6, Q within 1e-6 relative, actions within 1e-3")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
