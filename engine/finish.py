"""A planned search finished off: executed in the simulator, recorded and drawn.

Once the job graph ends, the Ray workers are idle and the driver would execute and
draw one search after another on one core. So :func:`finish` is one function of
(world model, V-turn table, search) that the runner hands to the workers
(``workers.pool.WorkerPool.call_each``), a search per worker side by side, or runs
here when the job has no workers. Its answer holds everything the driver writes; the
driver writes it, since a cluster's workers do not see its results folder.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from wlplan.engine.execute import replay
from wlplan.engine.records import search_record
from wlplan.engine.results import draw_search_plots


@dataclass(frozen=True)
class Finished:
    """One search executed and drawn: what its results folder gets."""

    executed: list  # engine.execute.Executed per cycle (``after`` None when nothing writes it)
    pngs: dict[str, bytes] | None  # engine.results.PLOT_FILES -> PNG, or None without plots
    execution_s: float  # s in the simulator (0 for a closed-loop search: it ran as it planned)
    plots_s: float  # s drawing


def finish(model, vturn, hf, spec, plan, executed, record: dict, plots: bool) -> Finished:
    """Execute ``plan`` (an ``engine.search.Plan``) from pile ``hf`` unless ``executed``
    (a closed-loop search's) is given, and draw the search's plots if ``plots``.

    ``spec``: its ``engine.job.SearchSettings``; ``record``: the other fields of its
    ``engine.records.search_record``. ``model`` is not used: the signature is the one
    the workers call (``workers.actor.EvaluationWorker.call``). Without plots and
    without ``spec.save_piles`` nothing writes the executed piles: they are dropped
    (``after`` None) rather than sent back from a worker (15 × 230 KB a search).
    """
    t0 = time.perf_counter()
    if executed is None:
        executed = replay(hf, plan.cycles, vturn)
    t1 = time.perf_counter()
    pngs = None
    if plots:
        rec = search_record(settings=spec, plan=plan, executed=executed, **record)
        pngs = draw_search_plots(rec, hf, executed, spec)
    elif not spec.save_piles:
        executed = [replace(e, after=None) for e in executed]
    return Finished(executed, pngs, t1 - t0, time.perf_counter() - t1)


def shipped(plan):
    """``plan`` without its predicted piles (which :func:`finish` does not read), for the
    trip to a worker."""
    return replace(plan, states=[])
