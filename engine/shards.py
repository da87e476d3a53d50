"""Pile shards: the searches of whole piles planned on one worker.

Searches of one pile share states (the same root, the same subtrees at every depth)
and searches of two piles share none. So a job of many piles can hand each worker
whole piles: the worker runs their searches as one job graph of its own
(``engine.coordinator.Coordinator`` on ``workers.backends.LocalBackend``) against
the job's state cache, and sends back only the plans. Nothing per state crosses a
process: no hashing, packing or child rebuilding in this process, no Ray call per
batch, and the coordinator's work runs on the workers' cores. A worker plans several
piles at once (:func:`window_for`: the more searches a job graph holds, the wider its
batches), the largest first; each worker takes the next pile as soon as one of its
own is planned (``WorkerPool.stream_dealt``). Once none are left, a worker that has
planned all of its own computes a share of each round of those still planning
(``workers.backends.AssistedBackend``), so the job graph's last piles run on every core.

Rounds (this process dispatching every round's batches to all workers) remain for
jobs with few piles, where whole piles would leave workers idle, and for a cluster,
whose workers do not share this machine's disk (:func:`schedule_for`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from wlplan.engine.cache import CacheStats, StateCache
from wlplan.engine.coordinator import Coordinator
from wlplan.engine.execute import closed_loop
from wlplan.engine.search import plan
from wlplan.models.errors import InputError

SCHEDULES = ("auto", "piles", "rounds")


def search_of(spec, hf, vturn, on_cycle):
    """The search generator of one SearchSettings on pile ``hf``: Algorithm 1, open or
    closed loop; ``on_cycle(n)`` after each planned cycle."""
    kw = dict(strategy=spec.strategy, depth=spec.depth, horizon=spec.horizon,
              settings=spec.evaluation(), on_cycle=on_cycle)
    if spec.closed_loop:
        return closed_loop(hf, vturn, **kw)
    return plan(hf, **kw)


def schedule_for(schedule: str, *, n_piles: int, workers: int, local: bool) -> str:
    """``"piles"`` or ``"rounds"`` for a job of ``n_piles`` piles on ``workers`` workers.

    ``auto`` takes piles where every worker shares this machine's disk (``local``) and
    the piles are at least two per worker (with fewer, a worker would sit idle for
    want of piles), or there is one worker; rounds otherwise. ``piles`` on a cluster
    is refused: its workers cannot reach the state cache.
    """
    if schedule not in SCHEDULES:
        raise InputError(f"--schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
    if schedule == "piles" and not local:
        raise InputError("--schedule piles needs the embedded Ray (no --address): a "
                         "cluster's workers do not share this machine's state cache")
    if schedule != "auto":
        return schedule
    return "piles" if local and (workers == 1 or n_piles >= 2 * workers) else "rounds"


def _cost(spec) -> float:
    """A rough size of one search, for ordering piles largest first: its cycles, times
    the depth of a tree search."""
    return spec.horizon * (spec.depth if spec.strategy == "tree" else 1)


WIDE = 5  # piles a worker plans at once at the least (window_for)


def window_for(n: int, workers: int) -> int:
    """How many piles a worker plans at once, for ``n`` piles on ``workers`` workers: a
    ``2 × workers``-th of them, but at least ``WIDE`` (or a worker's whole share, where
    that is fewer): 20 piles on two workers: 5; ten: 5; four: 2. The more searches a job
    graph holds, the wider its batches (a prediction costs ~13 % less with five piles at
    once than with one, docs/engine.md), so a small job is dealt out at once rather than
    held back for balance; of a large one, half is dealt at the start and the rest goes
    to whichever worker frees a place first. When none are left, each worker still holds
    a window: a worker that finishes its own then computes a share of the others'
    batches (``workers.backends.AssistedBackend``), which is what balances the end."""
    w = max(workers, 1)
    return max(1, math.ceil(n / (2 * w)), min(WIDE, math.ceil(n / w)))


@dataclass
class Shards:
    """Runs a job's searches pile by pile on a :class:`workers.pool.WorkerPool`; with
    the coordinator's counters (``rounds``, ``waited``, ``failed``) summed over the
    workers, for ``job.json``."""

    pool: object
    cache: StateCache  # the job's store: each worker opens its own view of it
    every_s: float = 0.5  # how often a worker reports its cycles
    rounds: int = 0
    waited: int = 0
    failed: dict = field(default_factory=dict)

    def run(self, specs: list, piles: dict, on_cycles) -> dict[str, tuple]:
        """Plan every search of ``specs`` (``piles``: PileSource -> Heightfield);
        returns {label: (result, counters)} like ``Coordinator.run``. ``on_cycles(n)``:
        n more cycles planned, somewhere."""
        by_pile: dict = {}
        for s in specs:
            by_pile.setdefault(s.pile, []).append(s)
        order = sorted(by_pile, key=lambda p: -sum(_cost(s) for s in by_pile[p]))
        items = [(by_pile[p], piles[p]) for p in order]
        path = None if self.cache.path is None else str(self.cache.path)
        window = window_for(len(items), len(self.pool))
        seen: dict[int, int] = {}  # worker -> cycles it reported (from 0 again if restarted)
        got: set[int] = set()  # piles whose plans are in
        done: dict[str, tuple] = {}
        for w, (kind, value) in self.pool.stream_dealt(plan_piles, items, window, path,
                                                       self.every_s, window):
            if kind == "cycles":
                if value > seen.get(w, 0):
                    on_cycles(value - seen.get(w, 0))
                seen[w] = value
            elif kind == "pile":
                k, results, failed = value
                if k not in got:  # a pile a restarted worker had sent may come again
                    got.add(k)
                    done.update(results)
                    self.failed.update(failed)
            else:
                rounds, waited, stats = value
                self.rounds += rounds
                self.waited += waited
                for name, n in stats.items():
                    setattr(self.cache.stats, name, getattr(self.cache.stats, name) + n)
        return done


_CACHES: dict[str | None, StateCache] = {}  # a worker's view of each store it planned against


def plan_piles(model, vturn, items: list, hand, cache_path: str | None, every_s: float,
               window: int):
    """On a worker (``EvaluationWorker.stream``): the searches of the piles it takes from
    ``hand`` (``workers.dealer.Hand``: indices into ``items``, each (SearchSettings of
    one pile, its Heightfield)), ``window`` piles at a time, as one job graph in this
    process against the store at ``cache_path``: a pile joins as soon as another's
    searches have all finished.

    Once the dealer has none left, the resting peers (``hand.helpers()``) compute a share
    of each round (``workers.backends.AssistedBackend``); when this worker has planned
    all it took, it rests itself (``hand.rest()``) and its peers may send it theirs.

    Yields ``(rows, waited_s, item)``: ``rows`` the predictions this process computed
    and ``waited_s`` the seconds it waited for peers, since the last item; ``item``
    ``("cycles", n)``, n cycles planned so far (at most every ``every_s`` seconds);
    ``("pile", (index, results, failed))`` when a pile's searches have all finished;
    and last ``("done", (rounds, waited, cache counts))``. The worker keeps
    its view of the store from job graph to job graph (opening one reads its whole
    index).
    """
    from wlplan.engine.cache import state_hash
    from wlplan.workers.backends import AssistedBackend

    hand.restart()  # after a restart: what this worker had taken goes back to the dealer
    cache = _CACHES.get(cache_path)
    if cache is None:
        cache = _CACHES[cache_path] = StateCache(None if cache_path is None
                                                 else Path(cache_path))
    cache.forget()
    before = CacheStats(**vars(cache.stats))
    cycles = [0]
    live: dict[int, set] = {}  # pile index -> labels of its searches

    def count(_n):
        cycles[0] += 1

    def searches_of(k: int) -> dict:
        specs, hf = items[k]
        live[k] = {s.label for s in specs}
        return {s.label: search_of(s, hf, vturn, count) for s in specs}

    def more(idle: bool):
        if len(live) >= window and not idle:
            return {}
        k = hand.take()
        return None if k is None else searches_of(k)

    first: dict = {}
    while len(live) < window and (k := hand.take()) is not None:
        first.update(searches_of(k))
    backend = AssistedBackend(model, vturn, state_key=state_hash, helpers=hand.helpers,
                              lost=hand.lost, me=hand.worker)
    coord = Coordinator(backend, model_id=model.identity, vturn_id=vturn.param_hash,
                        cache=cache)
    told = [0, 0.0]  # rows and waited seconds reported so far

    def since() -> tuple[int, float]:
        rows, waited = backend.rows - told[0], backend.waited_s - told[1]
        told[:] = backend.rows, backend.waited_s
        return rows, waited

    def finished(done: dict):
        for k in [k for k, labels in live.items()
                  if all(lb in done or lb in coord.failed for lb in labels)]:
            labels = live.pop(k)
            results = {lb: done.pop(lb) for lb in labels if lb in done}
            failed = {lb: coord.failed[lb] for lb in labels if lb in coord.failed}
            yield k, results, failed

    steps = coord.steps(first, more=more)
    last = time.monotonic()
    while True:
        try:
            done = next(steps)
        except StopIteration as stop:
            done = stop.value
            break
        for k, results, failed in finished(done):
            cache.flush()  # the pile's answers are on disk before its plans are sent
            yield *since(), ("pile", (k, results, failed))
            hand.done(k)
        if time.monotonic() - last >= every_s:
            last = time.monotonic()
            yield *since(), ("cycles", cycles[0])
    for k, results, failed in finished(done):
        yield *since(), ("pile", (k, results, failed))
        hand.done(k)
    hand.rest()  # nothing left here or at the dealer: peers may send their batches
    yield *since(), ("cycles", cycles[0])
    stats = {k: v - getattr(before, k) for k, v in vars(cache.stats).items()}
    yield 0, 0.0, ("done", (coord.rounds, coord.waited, stats))
