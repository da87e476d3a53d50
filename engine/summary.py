"""``job.json``: what one run of a job did, chained to the earlier runs OUT still holds.

A run that finishes writes its :class:`engine.records.JobSummary`; a run stopped by
Ctrl-C or SIGTERM writes one marked ``interrupted``. Each keeps, under
``previous_runs``, the earlier runs whose results are still in OUT, so ``wlplan
report`` counts every run a job's results cost.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import replace
from pathlib import Path

from wlplan.engine.records import Computed, JobSummary, Machine, Worker
from wlplan.engine.results import write_json
from wlplan.models.errors import InputError

log = logging.getLogger(__name__)


def write_finished(out: Path, *, job: str, records: dict, fresh: list, reused: int, coord,
                   cache, workers: list[dict], wall_s: float, t_start: float,
                   phases: dict[str, float] | None = None,
                   driver_cpu_s: float | None = None, finished_aside: int = 0) -> None:
    """job.json for a run that got to its end: ``records`` ({label: SearchRecord}) of all
    its searches, ``fresh`` the ones it computed, ``reused`` how many it read back,
    ``finished_aside`` how many of those an aside process executed and drew."""
    summary = JobSummary(
        job=job, searches=tuple(records), wall_clock_s=wall_s,
        driver_cpu_s=None if driver_cpu_s is None else round(driver_cpu_s, 3),
        reused_searches=reused,
        computed_this_run=Computed(sum(r.predictions.computed for r in fresh),
                                   sum(r.expansions.computed for r in fresh)),
        rounds=coord.rounds, shared_in_flight=coord.waited, cache=replace(cache.stats),
        workers=tuple(Worker(**w) for w in workers), machine=Machine.here(),
        total_wall_clock_s=time.perf_counter() - t_start,
        previous_runs=earlier_runs(out / "job.json", reused=bool(reused),
                                   written={r.label for r in fresh}),
        failed=dict(coord.failed), phases=dict(phases or {}), finished_aside=finished_aside)
    write_json(out / "job.json", summary.to_json())


def write_interrupted(out: Path, *, job, written: set[str], reused: int, coord, cache, pool,
                      t0: float, t_start: float) -> None:
    """job.json for a run stopped part-way: its time, rounds and cache counts.

    Written on the way out of a Ctrl-C or SIGTERM, so nothing here may block: the
    workers are asked for their counters with a short timeout, and a failure to
    record is logged, never raised over the interrupt. ``written``: the labels whose
    results this run wrote before it stopped (they replaced their earlier ones).
    """
    try:
        workers = [] if pool is None else pool.info(timeout_s=2.0)
    except Exception:  # noqa: BLE001 - a dying pool: its counters are lost, the run is not
        workers = []
    now = time.perf_counter()
    try:
        summary = JobSummary(
            job=job.name, searches=tuple(s.label for s in job.searches), interrupted=True,
            wall_clock_s=now - t0, reused_searches=reused, rounds=coord.rounds,
            cache=replace(cache.stats), workers=tuple(Worker(**w) for w in workers),
            machine=Machine.here(), total_wall_clock_s=now - t_start,
            previous_runs=earlier_runs(out / "job.json", reused=bool(reused), written=written))
        write_json(out / "job.json", summary.to_json())
    except Exception:  # noqa: BLE001 - the interrupt is what the caller must see
        log.exception("could not record the interrupted run in %s", out / "job.json")


def earlier_runs(path: Path, *, reused: bool, written: set[str]) -> tuple[JobSummary, ...]:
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
