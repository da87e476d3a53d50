"""The coordinator: many searches advanced together, their requests merged and batched.

Each search is the very generator the serial evaluator drives
(``engine.search.plan`` / ``engine.execute.closed_loop``). Per round, the
coordinator collects the pending request of every live search, deduplicates
them against each other and the cache, cuts what is left into batches for the
backend (in-process, or Ray actors), stores the answers in the cache and sends
each search its own answer. Progress lives in the cache, so a killed job
rerun resumes where it stopped, and a finished one computes nothing.
"""

from __future__ import annotations

import logging
import math
import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from engine.cache import StateCache, eval_key, expand_key, state_hash, unpack
from engine.evaluators import Counters
from engine.search import Evaluate, Expand, Settings
from models.heightfield import Heightfield
from workers import evaluation

log = logging.getLogger(__name__)


def _settings_kw(s: Settings) -> dict:
    return dict(weights=s.weights, norm=s.norm, region=s.region, fixed_action=s.fixed_action)


class LocalBackend:
    """Batches computed in this process (no Ray): for tests and one-core runs."""

    def __init__(self, model, vturn):
        self.model, self.vturn = model, vturn

    def __len__(self) -> int:
        return 1

    def evaluate(self, batches: list[tuple[list, Settings]]) -> list[list[np.ndarray]]:
        return [evaluation.evaluate_states(self.model, self.vturn, states, **_settings_kw(s))
                for states, s in batches]

    def expand(self, batches: list[tuple[list, np.ndarray, np.ndarray]]) -> list[list]:
        return [[h.z for h in evaluation.expand_states(self.model, states, p, a)]
                for states, p, a in batches]

    def end_round(self) -> None:
        pass


class RayBackend:
    """Batches sent to a :class:`workers.pool.WorkerPool`; states travel by reference."""

    def __init__(self, pool):
        self.pool = pool

    def __len__(self) -> int:
        return len(self.pool)

    def evaluate(self, batches):
        futs = [self.pool.submit("evaluate", [self.pool.put(state_hash(h), h) for h in states],
                                 _settings_kw(s)) for states, s in batches]
        return self.pool.gather(futs)

    def expand(self, batches):
        futs = [self.pool.submit("expand", [self.pool.put(state_hash(h), h) for h in states],
                                 p, a) for states, p, a in batches]
        # Workers send back only the changed box of each child (workers.evaluation.diff_patch).
        return [[evaluation.apply_patch(h.z, patch) for h, patch in zip(b[0], got, strict=True)]
                for b, got in zip(batches, self.pool.gather(futs), strict=True)]

    def end_round(self) -> None:
        self.pool.end_round()


@dataclass
class _Live:
    gen: object
    request: object
    counters: Counters = field(default_factory=Counters)


class Coordinator:
    """Advances a job graph of searches level by level against a backend and a cache."""

    def __init__(self, backend, *, model_id: str, vturn_id: str, cache: StateCache | None = None,
                 batch_rows: int = 256, flush_every_s: float = 2.0):
        self.backend, self.model_id, self.vturn_id = backend, model_id, vturn_id
        self.cache = cache if cache is not None else StateCache(None)
        self.batch_rows = batch_rows
        # A Zarr segment costs ~10 ms to create whatever its size, and rounds can be ~50 ms:
        # writing every round cost a fifth of a one-search job. A killed run loses at most
        # this many seconds of work.
        self.flush_every_s = flush_every_s
        self.rounds = 0

    def run(self, searches: dict[str, object]) -> dict[str, tuple[object, Counters]]:
        """Drive every search generator to its end; returns {label: (result, counters)}."""
        live: dict[str, _Live] = {}
        done: dict[str, tuple[object, Counters]] = {}
        for label, gen in searches.items():
            self._advance(label, _Live(gen, None), None, live, done, first=True)
        last_flush = time.monotonic()
        try:
            while live:
                self.rounds += 1
                answers = self._round(live)
                self.backend.end_round()
                if time.monotonic() - last_flush >= self.flush_every_s:
                    self.cache.flush(wait=False)  # whole rounds reach disk together
                    last_flush = time.monotonic()
                for label in list(live):
                    self._advance(label, live[label], answers[label], live, done)
        except BaseException:
            try:  # on an error or Ctrl-C too, what was computed is kept for the rerun
                self.cache.flush()
            except Exception:  # noqa: BLE001 - the original error is the one to report
                log.exception("could not write the cache's last entries")
            raise
        self.cache.flush()
        return done

    def _advance(self, label, item: _Live, answer, live, done, *, first=False) -> None:
        try:
            item.request = next(item.gen) if first else item.gen.send(answer)
            live[label] = item
        except StopIteration as stop:
            live.pop(label, None)
            done[label] = (stop.value, item.counters)

    # --- one round: merge, dedupe, batch, dispatch, answer ------------------------------

    def _round(self, live: dict[str, _Live]) -> dict[str, list]:
        evals, children = {}, {}  # key -> answer, filled from the cache or the backend
        eval_todo: dict[str, tuple] = {}  # key -> (state, settings, requester)
        exp_todo: dict[str, tuple] = {}  # key -> (state, pose, a_load, requester)
        keys: dict[str, list[str]] = {}
        for label, item in live.items():
            req = item.request
            if isinstance(req, Evaluate):
                ks = [eval_key(state_hash(h), self.model_id, self.vturn_id, req.settings)
                      for h in req.states]
                for k, h in zip(ks, req.states, strict=True):
                    if k not in evals and k not in eval_todo:
                        hit = self.cache.get_eval(k)
                        if hit is None:
                            eval_todo[k] = (h, req.settings, label)
                        else:
                            evals[k] = hit
            elif isinstance(req, Expand):
                ks = [expand_key(state_hash(h), self.model_id, p, a)
                      for h, p, a in zip(req.states, req.poses, req.a_load, strict=True)]
                for k, h, p, a in zip(ks, req.states, req.poses, req.a_load, strict=True):
                    if k not in children and k not in exp_todo:
                        hit = self.cache.get_child(k, h)
                        if hit is None:
                            exp_todo[k] = (h, p, a, label)
                        else:
                            children[k] = hit
            else:
                raise TypeError(f"unknown request {type(req).__name__} from {label}")
            keys[label] = ks
        self._compute_evals(eval_todo, evals, live)
        self._compute_children(exp_todo, children, live)
        answers = {}
        for label, item in live.items():
            if isinstance(item.request, Evaluate):
                answers[label] = [evals[k] for k in keys[label]]
                item.counters.requested += sum(len(c) for c in answers[label])
            else:
                answers[label] = [children[k] for k in keys[label]]
                item.counters.expansions_requested += len(keys[label])
        return answers

    def _batches(self, n_items: int, rows_per_item: float) -> int:
        """Items per batch: about ``batch_rows`` rows, and at least one batch per worker."""
        per = max(1, int(self.batch_rows / max(rows_per_item, 1.0)))
        return max(1, min(per, math.ceil(n_items / max(len(self.backend), 1))))

    def _compute_evals(self, todo: dict, out: dict, live) -> None:
        if not todo:
            return
        by_settings = defaultdict(list)
        for k, (h, s, label) in todo.items():
            by_settings[s].append((k, h, label))
        batches, owners = [], []
        for s, items in by_settings.items():
            step = self._batches(len(items), 15.0)
            for i in range(0, len(items), step):
                chunk = items[i : i + step]
                batches.append(([h for _, h, _ in chunk], s))
                owners.append(chunk)
        for chunk, rows in zip(owners, self.backend.evaluate(batches), strict=True):
            for (k, _, label), r in zip(chunk, rows, strict=True):
                c = unpack(r)
                out[k] = c
                self.cache.put_eval(k, c)
                live[label].counters.computed += len(c)

    def _compute_children(self, todo: dict, out: dict, live) -> None:
        if not todo:
            return
        items = list(todo.items())
        # A Φ expansion weighs as 4 candidate rows: a worker's Φ activations and the states
        # it holds for a call grow with the batch (256 per call measured 1.25 GB per worker,
        # 64 per call costs no throughput).
        step = self._batches(len(items), 4.0)
        batches, owners = [], []
        for i in range(0, len(items), step):
            chunk = items[i : i + step]
            batches.append(([v[0] for _, v in chunk], np.array([v[1] for _, v in chunk]),
                            np.array([v[2] for _, v in chunk])))
            owners.append(chunk)
        for chunk, zs in zip(owners, self.backend.expand(batches), strict=True):
            for (k, (parent, _, _, label)), z in zip(chunk, zs, strict=True):
                child = Heightfield(z, parent.origin, parent.cell)
                out[k] = child
                self.cache.put_child(k, child)
                live[label].counters.expansions_computed += 1
