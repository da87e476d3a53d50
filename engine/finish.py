"""A planned search finished off: executed in the simulator, recorded and drawn.

Once the job graph ends, the Ray workers are idle and the driver would execute and
draw one search after another on one core. So :func:`finish` is one function of
(world model, V-turn table, search) that the runner hands to the workers
(``workers.pool.WorkerPool.call_each``), a search per worker side by side, or runs
here when the job has no workers. Its answer holds everything the driver writes; the
driver writes it, since a cluster's workers do not see its results folder.

A job graph run in this process leaves the machine's other cores idle. An
:class:`Aside` is a process started beside it that finishes each search as soon as
the job graph has planned it, while the job graph goes on with the others.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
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


class Aside:
    """One process beside a job graph planned in this process, that runs :func:`finish`
    for each search as soon as the job graph has planned it (:meth:`send`), one at a
    time, in the order sent.

    Made when the run starts, so that the process's own start (an interpreter importing
    the simulator and matplotlib, then a warm-up loading and a warm-up figure: about
    2 CPU-s) overlaps the run's loading on another core, and its first search costs no
    more than its others. Once the job graph ends, this process takes back the searches
    the aside has not started on, latest first (:meth:`take_unstarted`), and computes
    them itself while the aside works through the earliest; :meth:`take` returns a sent
    search's Finished, the aside's answer or, where its process has died, :func:`finish`
    run here, so nothing is lost. The answers are those this process would compute: the
    same function on the same arguments (PNG bytes included; tested).
    """

    def __init__(self):
        # spawn, not fork: this process may already hold torch's and Zarr's threads
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_start_aside)
        self._lock = threading.Lock()
        self._queued: list[str] = []  # sent, not yet handed to the process, oldest first
        self._args: dict[str, tuple] = {}  # label -> finish's arguments
        self._futures: dict[str, Future] = {}  # label -> handed to the process
        self._busy = self._pool.submit(_ready)  # the process starts now, not at a search
        self._started = self._busy  # its answer: the process's pid
        self._busy.add_done_callback(self._next)
        self.answered = 0  # searches finished by the process (the rest: here)

    def __contains__(self, label: str) -> bool:
        return label in self._args

    @property
    def queued(self) -> tuple[str, ...]:
        """The labels sent that the process has not started on, oldest first."""
        with self._lock:
            return tuple(self._queued)

    def send(self, label: str, vturn, call: tuple) -> None:
        """Queue :func:`finish` for search ``label``; ``call``: its arguments after the
        world model and the V-turn table (it reads the table, not the model)."""
        with self._lock:
            self._args[label] = (vturn, *call)
            self._queued.append(label)
            idle = self._busy is None or self._busy.done()
        if idle:
            self._next()

    def _next(self, _done=None) -> None:
        # hands the process the oldest queued search once it is free (a done callback)
        with self._lock:
            if (self._busy is not None and not self._busy.done()) or not self._queued:
                return
            label = self._queued.pop(0)
            try:
                self._busy = self._pool.submit(finish, None, *self._args[label])
            except (BrokenProcessPool, RuntimeError):  # gone: take() computes it here
                self._busy = None
                return
            self._futures[label] = self._busy
        self._busy.add_done_callback(self._next)

    def take_unstarted(self) -> tuple[str, Finished] | None:
        """The latest sent search the process has not started on, computed here, with its
        label; None when there is none."""
        with self._lock:
            if not self._queued:
                return None
            label = self._queued.pop()
        return label, finish(None, *self._args.pop(label))

    def take(self, label: str) -> Finished:
        """The Finished of a search given to :meth:`send` (waiting for the process if it
        is on it). A failure inside :func:`finish` is raised here, as it would be
        without the aside."""
        with self._lock:  # queued: computed here; handed over: the process's answer
            if label in self._queued:
                self._queued.remove(label)
            future = self._futures.pop(label, None)
        args = self._args.pop(label)
        if future is not None:
            try:
                fin = future.result()
            except BrokenProcessPool:
                pass
            else:
                self.answered += 1
                return fin
        return finish(None, *args)

    def close(self) -> None:
        """Stop the process (what it has not started is dropped); returns once it is gone.
        Where every search it was handed has been answered, the process holds nothing
        this one needs (its answers came back whole, it writes no file), so it is ended
        with SIGTERM rather than waited for through its interpreter's exit (a third of a
        second with matplotlib and Numba loaded, which this process's own exit would
        wait for). Where it is still on a search (a run that failed or was interrupted),
        it is asked to stop after that search, as the pool does."""
        with self._lock:
            self._queued.clear()
            idle = all(f.done() for f in (self._busy, *self._futures.values())
                       if f is not None)
        pid = (self._started.result() if idle and self._started.done()
               and self._started.exception() is None else None)
        if pid is not None:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:  # gone already
                pass
        self._pool.shutdown(wait=True, cancel_futures=True)


def _start_aside() -> None:
    # Ctrl-C reaches the whole process group: the run in the parent handles it (and
    # closes this process), so the aside does not print a traceback of its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401 - what draw_search_plots imports on first use

    _warm_up()


def _warm_up() -> None:
    """Pay now, while the run in the parent is still loading, what the aside's first search
    would otherwise pay cold: the simulator's compiled kernels (read from Numba's disk
    cache) and matplotlib's first drawing (fonts, the Agg renderer, the PNG writer).
    Nothing here is kept: the figure is closed, the loading's answer dropped."""
    import io

    import matplotlib.pyplot as plt
    import numpy as np
    from wlplan.models.heightfield import Heightfield
    from wlplan.models.simulator import A_LOAD_INITIAL, simulate

    z = np.zeros((40, 40), np.float32)
    z[:, 20:] = 1.0  # a 1 m step 1 m ahead of the dig point: the bucket meets soil
    simulate(Heightfield(z, (0.0, 0.0)), (1.0, 2.0, 0.0), A_LOAD_INITIAL)
    fig, ax = plt.subplots(figsize=(2, 2), dpi=110)
    im = ax.imshow(z, origin="lower", cmap="terrain")
    ax.contour(z, levels=[0.5], colors="k", linewidths=0.4)
    ax.bar([1, 2], [1, 2], 0.4, hatch="//", ec="k", lw=0.3, label="bar")
    ax.annotate("1", (1, 1), fontsize=7, bbox=dict(boxstyle="round,pad=0.15", fc="w"))
    ax.set_title("warm-up")
    ax.legend(fontsize=8)
    fig.colorbar(im, ax=ax, label="m")
    fig.savefig(io.BytesIO(), bbox_inches="tight", format="png")
    plt.close(fig)


def _ready() -> int:
    return os.getpid()
