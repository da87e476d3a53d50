"""Running a job: validate, start the backend, drive the job graph, execute, write results."""

from __future__ import annotations

import time
from pathlib import Path

from engine.cache import StateCache
from engine.coordinator import Coordinator, LocalBackend, RayBackend
from engine.execute import closed_loop, replay
from engine.job import Job
from engine.results import record, write_heightfields, write_json, write_search_outputs
from engine.scenario import vturn_table_for
from engine.search import plan


def load_model(name: str):
    """The job's world model: the shipped networks or the simulator oracle."""
    from models.errors import InputError
    from models.world_model import OracleWorldModel

    if name == "oracle":
        return OracleWorldModel()
    try:
        import torch

        from models.neural import NeuralWorldModel
    except ImportError:
        raise InputError("the neural world model is not installed; use model = 'oracle'") from None
    # Small batched nets run fastest on one thread (measured 0.33 vs 2.4+ ms per candidate on
    # this 2-core box); parallelism comes from one worker process per core instead.
    torch.set_num_threads(1)
    return NeuralWorldModel.load()


def run_job(job: Job, out: Path, *, workers: int | None = None, address: str | None = None,
            cache_path: Path | None = None, progress: bool = True, model=None) -> dict:
    """Run every search of ``job``; returns {label: result record}. Nothing is written
    before every pile, receiver and region has been checked."""
    t_start = time.perf_counter()
    out = Path(out)
    piles = {}
    for spec in job.searches:
        key = spec.scenario.pile
        if key not in piles:
            piles[key] = key.load()
        spec.scenario.check(piles[key])
    first = job.searches[0].scenario
    model = model if model is not None else load_model(job.model)
    vturn = vturn_table_for(first, out / "vturn_cache", progress=progress)
    if workers == 0:
        backend, pool = LocalBackend(model, vturn), None
    else:  # before anything is written: an unreachable cluster leaves no trace
        from workers.pool import WorkerPool

        pool = WorkerPool(model, vturn, workers=workers, address=address)
        backend = RayBackend(pool)
    out.mkdir(parents=True, exist_ok=True)
    cache = StateCache(cache_path if cache_path is not None else out / "cache.zarr")
    try:
        return _drive(job, out, piles, model, vturn, backend, pool, cache, progress, t_start)
    finally:
        if pool is not None:
            pool.shutdown()


def _drive(job, out, piles, model, vturn, backend, pool, cache, progress: bool,
           t_start: float) -> dict:
    from tqdm import tqdm

    coord = Coordinator(backend, model_id=model.identity, vturn_id=vturn.param_hash, cache=cache)
    total = sum(s.scenario.horizon for s in job.searches)
    t0 = time.perf_counter()
    with tqdm(total=total, desc=f"job {job.name}", unit="cycle", disable=not progress) as bar:
        gens = {s.label: _search(s, piles[s.scenario.pile], vturn, lambda n: bar.update(1))
                for s in job.searches}
        done = coord.run(gens)
    wall = time.perf_counter() - t0
    records = {}
    for spec in job.searches:
        result, counters = done[spec.label]
        records[spec.label] = _finish(spec, piles[spec.scenario.pile], result, counters, vturn,
                                      model, out, job, wall)
    summary = {"job": job.name, "searches": list(records), "wall_clock_s": wall,
               "rounds": coord.rounds, "cache": cache.stats.as_dict(),
               "workers": [] if pool is None else pool.info(),
               "machine": machine_info(),
               "total_wall_clock_s": time.perf_counter() - t_start}
    write_json(out / "job.json", summary)
    return records


def machine_info() -> dict:
    """Where the driver ran: what a reader needs to compare wall-clocks."""
    import os
    import platform

    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        mem = None  # JSON has no NaN
    return {"cpu": cpu or platform.processor() or platform.machine(),
            "cores": os.cpu_count(), "memory_gib": None if mem is None else round(mem, 1),
            "python": platform.python_version(), "system": platform.system()}


def _search(spec, hf, vturn, on_cycle):
    kw = dict(strategy=spec.strategy, depth=spec.depth, horizon=spec.scenario.horizon,
              settings=spec.scenario.settings(), on_cycle=on_cycle)
    if spec.closed_loop:
        return closed_loop(hf, vturn, **kw)
    return plan(hf, **kw)


def _finish(spec, hf, result, counters, vturn, model, out: Path, job: Job, wall: float) -> dict:
    if spec.closed_loop:
        result, executed = result
    else:
        executed = replay(hf, result.cycles, vturn)
    rec = record(scenario=spec.scenario, strategy=spec.strategy, depth=spec.depth,
                 closed_loop=spec.closed_loop, plan=result, executed=executed,
                 counters=counters.as_dict(), wall_s=wall)
    rec["world_model"] = model.identity
    rec["label"] = spec.label
    rec["wall_clock_s_job"] = wall  # searches share one job graph: this is the job's time
    folder = out / spec.label
    if spec.save_piles:
        write_heightfields(folder / "piles.zarr",
                           {"predicted": result.states,
                            "executed": [hf] + [e.after for e in executed]},
                           hf.origin, hf.cell)
    if job.plots:
        write_search_outputs(folder, rec, hf, result, executed, spec.scenario)
    else:
        write_json(folder / "results.json", rec)
    return rec
