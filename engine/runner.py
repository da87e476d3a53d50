"""Running a job: validate, start the backend, drive the job graph, execute, write results."""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import replace
from pathlib import Path

from wlplan.engine.cache import StateCache, state_hash
from wlplan.engine.coordinator import Coordinator, LocalBackend, RayBackend
from wlplan.engine.execute import closed_loop, replay
from wlplan.engine.job import Job
from wlplan.engine.loaders import load_model, vturn_table_for
from wlplan.engine.records import (
    Computed,
    JobSummary,
    Machine,
    ScenarioRecord,
    SearchRecord,
    Worker,
    search_record,
)
from wlplan.engine.results import PLOT_FILES, write_heightfields, write_json, write_search_outputs
from wlplan.engine.search import plan
from wlplan.models.digest import spec_digest
from wlplan.models.errors import InputError
from wlplan.models.simulator import SIM_VERSION

log = logging.getLogger(__name__)

# Bump when a change to the search, execution or record would make a stored result
# differ from what this code computes: finished searches are then run again.
SEARCH_VERSION = "search-1"


def run_job(job: Job, out: Path, *, workers: int | None = None, address: str | None = None,
            cache_path: Path | None = None, progress: bool = True, model=None,
            reuse: bool = True) -> dict:
    """Run every search of ``job``; returns {label: result record}. Nothing is written
    before every pile, receiver and region has been checked.

    With ``reuse``, a search whose ``OUT/<label>/results.json`` holds a finished result
    of the same search (same pile state, scenario, strategy, depth, world model and
    V-turn table: its ``search_key``) is not run again; its record is read back. The
    rest run as one job graph against the state cache as usual.
    """
    t_start = time.perf_counter()
    out = Path(out)
    piles = {}
    for spec in job.searches:
        if spec.pile not in piles:
            piles[spec.pile] = spec.pile.load()
        spec.check_site(piles[spec.pile])
    cores = os.cpu_count() or 1
    if address is None and workers is not None and workers > cores:
        # Each worker takes a core; more would only contend, and Ray would start
        # that many worker processes at once (99 of them brought this box to a halt).
        raise InputError(f"--workers {workers} is more than this machine's {cores} cores "
                         "(each worker takes one; use --address for a cluster)")
    _check_outputs(out, job, own_cache=cache_path is None)
    if address is not None and workers != 0:
        from wlplan.workers.pool import check_reachable

        # before the V-turn table, which a non-default receiver builds into OUT/
        check_reachable(address)
    first = job.searches[0]
    model = model if model is not None else load_model(job.model)
    vturn = vturn_table_for(first, out / "vturn_cache", progress=progress)
    keys = {s.label: search_key(s, piles[s.pile], model.identity, vturn.param_hash,
                                plots=job.plots)
            for s in job.searches}
    reused = {} if not reuse else {
        s.label: rec for s in job.searches
        if (rec := _finished(out, s, keys[s.label], plots=job.plots)) is not None}
    if len(reused) == len(job.searches) and address is None:  # nothing to run: no Ray
        workers = 0
    # A store given with --cache is opened (and refused if damaged or not a cache) before
    # anything is started or written; the default one lives in OUT, made below.
    cache = StateCache(cache_path) if cache_path is not None else None
    if workers == 0:
        backend, pool = LocalBackend(model, vturn), None
    else:  # before anything is written: an unreachable cluster leaves no trace
        from wlplan.workers.pool import WorkerPool

        pool = WorkerPool(model, vturn, workers=workers, address=address)
        backend = RayBackend(pool)
    out.mkdir(parents=True, exist_ok=True)
    cache = cache if cache is not None else StateCache(out / "cache.zarr")
    try:
        return _drive(job, out, piles, model, vturn, backend, pool, cache, progress, t_start,
                      keys, reused)
    finally:
        if pool is not None:
            pool.shutdown()


def _drive(job, out, piles, model, vturn, backend, pool, cache, progress: bool,
           t_start: float, keys: dict, reused: dict) -> dict:
    from tqdm import tqdm

    coord = Coordinator(backend, model_id=model.identity, vturn_id=vturn.param_hash, cache=cache)
    todo = [s for s in job.searches if s.label not in reused]
    total = sum(s.horizon for s in job.searches)
    done_before = sum(s.horizon for s in job.searches if s.label in reused)
    t0 = time.perf_counter()
    records = {}
    try:
        with tqdm(total=total, initial=done_before, desc=f"job {job.name}", unit="cycle",
                  disable=not progress) as bar:
            gens = {s.label: _search(s, piles[s.pile], vturn, lambda n: bar.update(1))
                    for s in todo}
            done = coord.run(gens) if gens else {}
        wall = time.perf_counter() - t0
        for spec in job.searches:
            if spec.label in reused:
                records[spec.label] = reused[spec.label]
                continue
            if spec.label in coord.failed:
                continue
            result, counters = done[spec.label]
            records[spec.label] = _finish(spec, piles[spec.pile], result, counters,
                                          vturn, model, out, job, wall, keys[spec.label])
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM through the CLI
        # What this run computed is in the cache and the rerun resumes from it, so its
        # time is part of the job's: recorded here, a resumed run chains it in
        # previous_runs and `wlplan report` counts it.
        _record_interrupted(job, out, coord, cache, pool, reused, records, t0, t_start)
        raise
    fresh = [records[s.label] for s in todo if s.label in records]
    summary = JobSummary(
        job=job.name, searches=tuple(records), wall_clock_s=wall, reused_searches=len(reused),
        computed_this_run=Computed(sum(r.predictions.computed for r in fresh),
                                   sum(r.expansions.computed for r in fresh)),
        rounds=coord.rounds, shared_in_flight=coord.waited, cache=replace(cache.stats),
        workers=() if pool is None else tuple(Worker(**w) for w in pool.info()),
        machine=Machine.here(), total_wall_clock_s=time.perf_counter() - t_start,
        previous_runs=_earlier_runs(out / "job.json", reused=bool(reused),
                                    written={s.label for s in todo if s.label in records}),
        failed=dict(coord.failed))
    write_json(out / "job.json", summary.to_json())
    if coord.failed:
        first, why = next(iter(coord.failed.items()))
        raise InputError(f"{len(coord.failed)} of {len(job.searches)} search(es) stopped, "
                         f"first {first}: {why}. The other {len(records)} search(es) "
                         f"finished and their results are in {out}; a rerun of the corrected "
                         "job reuses them")
    return records


def _check_outputs(out: Path, job: Job, *, own_cache: bool) -> None:
    """Refuse, before any work, an output in OUT that nothing could replace: a file
    where a folder goes or the reverse (found only after hours of compute otherwise)."""
    from wlplan.engine.results import check_search_outputs
    from wlplan.models.errors import InputError

    for name, folder in (("job.json", False), ("cache.zarr", True), ("vturn_cache", True)):
        if name == "cache.zarr" and not own_cache:
            continue  # --cache elsewhere: OUT/cache.zarr is not this run's
        p = out / name
        if os.path.lexists(p) and p.is_dir() != folder:
            raise InputError(f"{p} exists and is {'not ' if folder else ''}a folder; move it "
                             "aside")
    for spec in job.searches:
        folder = out / spec.label
        rel = folder.relative_to(out)
        for part in [*reversed(rel.parents)][1:] + [rel]:  # seed-0, seed-0/N15, ...
            p = out / part
            if os.path.lexists(p) and not p.is_dir():
                raise InputError(f"{p} exists and is not a folder (the results of "
                                 f"{spec.label} go there); move it aside")
        check_search_outputs(folder)


def search_key(spec, hf, model_id: str, vturn_id: str, *, plots: bool) -> str:
    """SHA-256 of everything a search's stored result depends on."""
    what = {"version": SEARCH_VERSION, "label": spec.label,
            "scenario": ScenarioRecord.of(spec).to_json(),
            "pile_state": state_hash(hf), "strategy": spec.strategy, "depth": spec.depth,
            "closed_loop": spec.closed_loop, "save_piles": spec.save_piles, "plots": plots,
            "model": model_id, "vturn": vturn_id, "simulator": SIM_VERSION}
    return spec_digest(what)


def _finished(out: Path, spec, key: str, *, plots: bool) -> SearchRecord | None:
    """The stored record of this exact search if it finished in ``out``, else None.

    results.json is written last (atomically), after the search's piles and plots,
    so a record with the right key means the search's outputs are complete. A
    damaged one is reported and the search runs again.
    """
    folder = out / spec.label
    path = folder / "results.json"
    if not path.exists():
        return None
    try:
        rec = SearchRecord.read(path)
    except InputError as exc:
        log.warning("%s; running the search again", exc)
        return None
    ok = rec.search_key == key and len(rec.cycles) == spec.horizon
    if not ok:
        return None  # another search's result (the job, model or table changed)
    wanted = ([folder / "piles.zarr"] if spec.save_piles or plots else []) + (
        [folder / name for name in PLOT_FILES] if plots else [])
    return rec if all(p.exists() for p in wanted) else None


def _earlier_runs(path: Path, *, reused: bool, written: set[str]) -> tuple[JobSummary, ...]:
    """The runs recorded in an earlier job.json, oldest first, that OUT still owes to.

    All of them are kept where this run reused finished searches (they computed
    them). Otherwise a run is kept if it wrote results that this run did not replace
    (``written``: the labels this run wrote; another job's searches in the same OUT,
    or this job's failed ones), and the last run if it was interrupted (this run
    resumed from what it cached); a run whose every result this run rewrote
    (``--fresh`` on a finished job) is dropped. An unreadable job.json gives none.
    """
    if not path.exists():
        return ()
    try:
        old = JobSummary.from_json(json.loads(path.read_text()), path)
    except (OSError, ValueError, InputError) as exc:
        log.warning("earlier runs in %s not kept (%s)", path, exc)
        return ()
    last = replace(old, previous_runs=())
    chain = (*old.previous_runs, last)
    if reused:
        return chain
    return tuple(r for r in chain if (r is last and r.interrupted) or set(r.searches) - written)


def _record_interrupted(job, out: Path, coord, cache, pool, reused: dict, records: dict,
                        t0: float, t_start: float) -> None:
    """job.json for a run stopped part-way: its time, rounds and cache counts.

    Written on the way out of a Ctrl-C or SIGTERM, so nothing here may block: the
    workers are asked for their counters with a short timeout, and a failure to
    record is logged, never raised over the interrupt.
    """
    try:
        workers = [] if pool is None else pool.info(timeout_s=2.0)
    except Exception:  # noqa: BLE001 - a dying pool: its counters are lost, the run is not
        workers = []
    now = time.perf_counter()
    # results written before the interrupt (in _finish) replaced their earlier ones
    written = {s.label for s in job.searches if s.label in records and s.label not in reused}
    summary = JobSummary(
        job=job.name, searches=tuple(s.label for s in job.searches), interrupted=True,
        wall_clock_s=now - t0, reused_searches=len(reused), rounds=coord.rounds,
        cache=replace(cache.stats), workers=tuple(Worker(**w) for w in workers),
        machine=Machine.here(), total_wall_clock_s=now - t_start,
        previous_runs=_earlier_runs(out / "job.json", reused=bool(reused), written=written))
    try:
        write_json(out / "job.json", summary.to_json())
    except Exception:  # noqa: BLE001 - the interrupt is what the caller must see
        log.exception("could not record the interrupted run in %s", out / "job.json")


def _search(spec, hf, vturn, on_cycle):
    kw = dict(strategy=spec.strategy, depth=spec.depth, horizon=spec.horizon,
              settings=spec.evaluation(), on_cycle=on_cycle)
    if spec.closed_loop:
        return closed_loop(hf, vturn, **kw)
    return plan(hf, **kw)


def _finish(spec, hf, result, counters, vturn, model, out: Path, job: Job, wall: float,
            key: str) -> dict:
    if spec.closed_loop:
        result, executed = result
    else:
        executed = replay(hf, result.cycles, vturn)
    # the search key lets a rerun reuse this result (run_job, reuse=True); the searches
    # share one job graph, so the wall-clock is the job's
    rec = search_record(settings=spec, plan=result, executed=executed,
                        counters=counters.as_dict(), wall_s=wall, world_model=model.identity,
                        label=spec.label, search_key=key, wall_clock_s_job=wall)
    folder = out / spec.label
    if spec.save_piles and not job.plots:  # with plots, write_search_outputs stores them
        write_heightfields(folder / "piles.zarr",
                           {"predicted": result.states,
                            "executed": [hf] + [e.after for e in executed]},
                           hf.origin, hf.cell)
    if job.plots:
        write_search_outputs(folder, rec, hf, result, executed, spec)
    else:
        write_json(folder / "results.json", rec.to_json())
    return rec
