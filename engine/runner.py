"""Running a job: validate, start the backend, drive the job graph, execute, write results.

What OUT holds and how it is written is ``engine.results``; which finished searches are
read back instead of run, ``engine.reuse``; the run's ``job.json``, ``engine.summary``.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

from wlplan.engine import summary
from wlplan.engine.cache import StateCache, state_hash
from wlplan.engine.coordinator import Coordinator
from wlplan.engine.finish import Aside, finish, shipped
from wlplan.engine.job import Job, job_file_text
from wlplan.engine.loaders import load_model, model_handle, vturn_table_for
from wlplan.engine.records import SearchRecord, search_record
from wlplan.engine.results import check_job_outputs, save_search
from wlplan.engine.reuse import finished, search_key
from wlplan.engine.shards import Shards, schedule_for, search_of
from wlplan.models.atomic import write_text
from wlplan.models.errors import InputError
from wlplan.workers.backends import LocalBackend, RayBackend

log = logging.getLogger(__name__)


def run_job(job: Job, out: Path, *, workers: int | None = None, address: str | None = None,
            cache_path: Path | None = None, progress: bool = True, model=None,
            reuse: bool = True, schedule: str = "auto",
            aside: bool = False) -> dict[str, SearchRecord]:
    """Run every search of ``job``; returns {label: result record}. Nothing is written
    before every pile, receiver and region has been checked.

    With ``reuse``, a search whose ``OUT/<label>/results.json`` holds a finished result
    of the same search (same pile state, settings, world model and V-turn table: its
    ``search_key``) is not run again; its record is read back. The rest run as one job
    graph against the state cache as usual.

    ``schedule`` (``engine.shards.schedule_for``): ``piles`` hands each Ray worker whole
    piles to plan, ``rounds`` has this process dispatch every round's batches to all of
    them, ``auto`` picks.

    ``aside`` (with ``workers=0``): a second process (``engine.finish.Aside``), started
    before the world model is loaded, executes and draws each search as soon as the job
    graph in this process has planned it. Same results; it uses a core the job graph
    leaves idle. Without it, ``workers=0`` runs everything in this process.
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
        # Each worker takes a core; more would only contend, and Ray would start that
        # many worker processes at once, enough to stall a small machine.
        raise InputError(f"--workers {workers} is more than this machine's {cores} cores "
                         "(each worker takes one; use --address for a cluster)")
    check_job_outputs(out, [s.label for s in job.searches], own_cache=cache_path is None)
    schedule_for(schedule, n_piles=len(piles), workers=1, local=address is None)  # checked
    if schedule == "piles" and workers == 0:
        raise InputError("--schedule piles hands whole piles to Ray workers, and --workers 0 "
                         "has none: the job would run in this process (drop one of the two)")
    if aside and workers != 0:
        raise InputError("an aside process finishes searches planned in this process "
                         "(workers=0); Ray workers finish their own")
    if address is not None and workers != 0:
        from wlplan.workers.pool import check_reachable

        # before the V-turn table, which a non-default receiver builds into OUT/
        check_reachable(address)
    # everything below until the job graph is loading: the aside's start overlaps it
    side = _aside() if aside else None
    try:
        return _run_checked(job, out, piles, workers=workers, address=address,
                            cache_path=cache_path, progress=progress, model=model, reuse=reuse,
                            schedule=schedule, side=side, t_start=t_start)
    finally:
        if side is not None:
            side.close()


def _aside() -> Aside | None:
    """An aside process, or None (after a warning) where this system cannot start one: the
    run then finishes every search here, as without it."""
    try:
        return Aside()
    except OSError as e:  # no process or semaphore to be had (a container's /dev/shm, say)
        log.warning("no aside process (%s): the plans are executed and drawn here", e)
        return None


def _run_checked(job: Job, out: Path, piles: dict, *, workers: int | None,
                 address: str | None, cache_path: Path | None, progress: bool, model,
                 reuse: bool, schedule: str, side: Aside | None,
                 t_start: float) -> dict[str, SearchRecord]:
    """run_job once its input is checked (and the aside, if any, started): the same
    arguments, plus ``piles`` ({engine.piles.PileSource: Heightfield}, loaded), ``side``
    (the aside or None) and ``t_start`` (``time.perf_counter()`` at run_job's start, s)."""
    if model is None:  # Ray workers load the shipped networks themselves
        model = load_model(job.model) if workers == 0 else model_handle(job.model)
    vturn = vturn_table_for(job.searches[0], out / "vturn_cache", progress=progress)
    keys = {s.label: search_key(s, piles[s.pile], model.identity, vturn.param_hash,
                                plots=job.plots)
            for s in job.searches}
    reused = {} if not reuse else {
        s.label: rec for s in job.searches
        if (rec := finished(out, s, keys[s.label], plots=job.plots)) is not None}
    if len(reused) == len(job.searches) and address is None:  # nothing to run: no Ray
        workers = 0
    # A store given with --cache, or OUT's own from an earlier run, is opened (and refused
    # if damaged, not a cache or another version's) before anything is started or written;
    # a new default one is made in OUT below.
    if cache_path is None and (out / "cache.zarr").exists():
        cache_path = out / "cache.zarr"
    cache = StateCache(cache_path) if cache_path is not None else None
    phases = {"prepare_s": time.perf_counter() - t_start}
    if workers == 0:
        backend, pool = LocalBackend(model, vturn), None
    else:  # before anything is written: an unreachable cluster leaves no trace
        from wlplan.workers.pool import WorkerPool

        pool = WorkerPool(model, vturn, workers=workers, address=address)
        backend = RayBackend(pool, state_hash)
        phases.update(pool.startup)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "job.toml", job_file_text(job))  # the folder alone reruns the job
    cache = cache if cache is not None else StateCache(out / "cache.zarr")
    run = _JobRun(job, out, piles, model, vturn, keys, reused, t_start, phases, schedule,
                  address is None, side)
    try:
        return run.drive(backend, pool, cache, progress=progress)
    finally:
        if pool is not None:
            pool.shutdown()


# The parts of a run, in order (job.json "phases", seconds): validating and loading the
# piles, model and V-turn table; starting (or joining) Ray; until every worker is ready;
# the job graph; replaying the plans in the simulator; drawing; writing results.
PHASES = ("prepare_s", "ray_start_s", "workers_ready_s", "job_graph_s", "execution_s",
          "plots_s", "writes_s")


@dataclass
class _JobRun:
    """One run of a job, checked and ready: what it plans with and what it reuses."""

    job: Job
    out: Path
    piles: dict  # PileSource -> its Heightfield
    model: object  # the world model
    vturn: object  # the V-turn table
    keys: dict[str, str]  # label -> search key
    reused: dict[str, SearchRecord]  # label -> finished record read back
    t_start: float  # perf_counter when the run began
    phases: dict[str, float]  # seconds per part of the run (PHASES), filled as it goes
    schedule: str  # "auto", "piles" or "rounds" (engine.shards.schedule_for)
    local: bool  # the workers share this machine (the embedded Ray)
    aside: Aside | None = None  # finishes searches beside the job graph (workers=0 only)

    def drive(self, backend, pool, cache, *, progress: bool) -> dict[str, SearchRecord]:
        """Every search not reused, as one job graph; then each executed and written."""
        from tqdm import tqdm

        job, reused = self.job, self.reused
        todo = [s for s in job.searches if s.label not in reused]
        schedule = "rounds" if pool is None else schedule_for(
            self.schedule, n_piles=len({s.pile for s in todo}), workers=len(pool),
            local=self.local)
        coord = Shards(pool, cache) if schedule == "piles" else Coordinator(
            backend, model_id=self.model.identity, vturn_id=self.vturn.param_hash, cache=cache)
        t0, cpu0 = time.perf_counter(), time.process_time()
        written: dict[str, SearchRecord] = {}  # searches of this run written so far
        try:
            with tqdm(total=sum(s.horizon for s in job.searches),
                      initial=sum(s.horizon for s in job.searches if s.label in reused),
                      desc=f"job {job.name}", unit="cycle", disable=not progress) as bar:
                if schedule == "piles":
                    done = coord.run(todo, self.piles, bar.update) if todo else {}
                else:
                    gens = {s.label: search_of(s, self.piles[s.pile], self.vturn,
                                               lambda n: bar.update(1)) for s in todo}
                    done = self._plan(coord, gens, todo) if gens else {}
            wall, driver_cpu = time.perf_counter() - t0, time.process_time() - cpu0
            self.phases["job_graph_s"] = wall
            planned = [s for s in todo if s.label not in coord.failed]
            for spec, fin in self._finished(planned, done, pool, wall):
                written[spec.label] = self._write(spec, *done[spec.label], fin, wall)
            records = {s.label: reused[s.label] if s.label in reused else written[s.label]
                       for s in job.searches if s.label in reused or s.label in written}
        except KeyboardInterrupt:  # Ctrl-C, or SIGTERM through the CLI
            # What this run computed is in the cache and the rerun resumes from it, so its
            # time is part of the job's: recorded here, a resumed run chains it in
            # previous_runs and `wlplan report` counts it.
            summary.write_interrupted(self.out, job=job, reused=len(reused), coord=coord,
                                      cache=cache, pool=pool, t0=t0, t_start=self.t_start,
                                      written=set(written))
            raise
        summary.write_finished(self.out, job=job.name, records=records,
                               fresh=[records[s.label] for s in todo if s.label in records],
                               reused=len(reused), coord=coord, cache=cache,
                               workers=[] if pool is None else pool.info(), wall_s=wall,
                               t_start=self.t_start, phases=self._phases(),
                               driver_cpu_s=driver_cpu,
                               finished_aside=0 if self.aside is None else self.aside.answered)
        if coord.failed:
            first, why = next(iter(coord.failed.items()))
            raise InputError(f"{len(coord.failed)} of {len(job.searches)} search(es) stopped, "
                             f"first {first}: {why}. The other {len(records)} search(es) "
                             f"finished and their results are in {self.out}; a rerun of the "
                             "corrected job reuses them")
        return records

    def _plan(self, coord, gens: dict, todo) -> dict:
        """``coord.run(gens)``; with an aside, each search planned is sent to it at the end
        of the round that finished it, while the job graph goes on with the others."""
        if self.aside is None:
            return coord.run(gens)
        specs = {s.label: s for s in todo}
        seen: set[str] = set()  # finished searches looked at (sent, or nothing left to do)
        steps = coord.steps(gens)
        while True:
            try:
                done = next(steps)
            except StopIteration as stop:
                return stop.value
            for label in done.keys() - seen:
                seen.add(label)
                # the drawing reads no timing field: the job's wall-clock is not known
                # yet, and the record written (_write) carries it
                call = self._call(specs[label], done[label], 0.0)
                if self._worth_a_trip(call):
                    self.aside.send(label, self.vturn, call)

    def _call(self, spec, planned, wall: float) -> tuple:
        """The arguments of ``engine.finish.finish`` after (model, V-turn table) for one
        planned search (``planned``: its (result, counters))."""
        result, counters = planned
        plan_, executed = result if spec.closed_loop else (result, None)
        return (self.piles[spec.pile], spec, shipped(plan_), executed,
                self._record_fields(spec, counters, wall), self.job.plots)

    def _worth_a_trip(self, call: tuple) -> bool:
        # a closed-loop search (executed as it was planned) without plots has nothing
        # left to do: finished here at once
        return call[3] is None or self.job.plots

    def _phases(self) -> dict[str, float]:
        """PHASES in order, rounded to ms."""
        return {k: round(self.phases[k], 3) for k in PHASES if k in self.phases}

    def _record_fields(self, spec, counters, wall: float) -> dict:
        # the search key lets a rerun reuse this result (run_job, reuse=True); the searches
        # share one job graph, so the wall-clock is the job's
        return dict(counters=counters.as_dict(), wall_s=wall, world_model=self.model.identity,
                    label=spec.label, search_key=self.keys[spec.label], wall_clock_s_job=wall)

    def _finished(self, planned, done, pool, wall: float):
        """Yields (spec, Finished) for every planned search in order, executed in the
        simulator (a closed-loop one executed as it went) and drawn (``engine.finish``):
        on the workers side by side where there are any, else here, and with an aside
        partly there (``engine.finish.Aside``: what it has not started on is taken back
        and computed here, latest first, while it finishes the rest).

        The phases stay wall-clock: the seconds spent here, less the caller's writes
        (``writes_s``) in between, are split between execution and plots by their shares
        of the time the searches took where they ran.
        """
        calls = [self._call(spec, done[spec.label], wall) for spec in planned]
        remote = [pool is not None and self._worth_a_trip(c) for c in calls]
        t0, writes0 = time.perf_counter(), self.phases.get("writes_s", 0.0)
        sent = [c for c, r in zip(calls, remote, strict=True) if r]
        answers = iter(pool.call_each(finish, sent) if sent else ())
        here = {}  # label -> Finished taken back from the aside
        while self.aside is not None and (taken := self.aside.take_unstarted()) is not None:
            here[taken[0]] = taken[1]
        exec_s = plots_s = 0.0
        for spec, c, r in zip(planned, calls, remote, strict=True):
            if r:
                fin = next(answers)
            elif spec.label in here:
                fin = here.pop(spec.label)
            elif self.aside is not None and spec.label in self.aside:
                fin = self.aside.take(spec.label)
            else:
                fin = finish(self.model, self.vturn, *c)
            exec_s, plots_s = exec_s + fin.execution_s, plots_s + fin.plots_s
            yield spec, fin
        spent = time.perf_counter() - t0 - (self.phases.get("writes_s", 0.0) - writes0)
        share = exec_s / (exec_s + plots_s) if exec_s + plots_s > 0 else 1.0
        self._add("execution_s", spent * share)
        self._add("plots_s", spent * (1.0 - share))

    def _write(self, spec, result, counters, fin, wall: float) -> SearchRecord:
        """The results folder of one finished search (``fin``: its engine.finish.Finished)."""
        t0 = time.perf_counter()
        plan_ = result[0] if spec.closed_loop else result
        rec = search_record(settings=spec, plan=plan_, executed=fin.executed,
                            **self._record_fields(spec, counters, wall))
        save_search(self.out / spec.label, rec, self.piles[spec.pile], plan_, fin.executed,
                    spec, plots=self.job.plots, pngs=fin.pngs)
        self._add("writes_s", time.perf_counter() - t0)
        return rec

    def _add(self, key: str, seconds: float) -> None:
        self.phases[key] = self.phases.get(key, 0.0) + seconds

