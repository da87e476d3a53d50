"""Where the coordinator's batches are computed: in this process, or on Ray workers.

A backend takes the batches of one round (``evaluate``: states and their settings;
``expand``: states, poses and actions), computes or submits them, and ``gather`` hands
back their answers, candidate rows per state or the children
(``workers.evaluation.Child``: the state and the box its loading changed). Both run
``workers.evaluation``, so a local answer and a distributed one are the same code's.
"""

from __future__ import annotations

import numpy as np
from wlplan.models.candidates import Settings
from wlplan.workers import evaluation


class LocalBackend:
    """Batches computed in this process (no Ray): for tests and one-core runs.

    ``evaluate`` / ``expand`` compute at once; ``gather`` hands back what they did.
    """

    pipelined = False  # nothing to overlap: the coordinator runs one round at a time

    def __init__(self, model, vturn):
        self.model, self.vturn = model, vturn

    def __len__(self) -> int:
        return 1

    def evaluate(self, batches: list[tuple[list, Settings]]) -> list[list[np.ndarray]]:
        return [evaluation.evaluate_states(self.model, self.vturn, states, s)
                for states, s in batches]

    def expand(self, batches: list[tuple[list, np.ndarray, np.ndarray]]) -> list[list]:
        return [[evaluation.child_of(parent, h) for parent, h in
                 zip(states, evaluation.expand_states(self.model, states, p, a), strict=True)]
                for states, p, a in batches]

    def gather(self, pending):
        return pending

    def end_round(self) -> None:
        pass


class RayBackend:
    """Batches sent to a :class:`workers.pool.WorkerPool`; states travel by reference.

    ``evaluate`` / ``expand`` only submit (they return the calls in flight);
    ``gather`` waits for them, so the coordinator can prepare one group of searches
    while the workers compute another's. ``state_key`` names a pile state by its
    content (``engine.cache.state_hash``): a state is put into the object store once.
    """

    pipelined = True

    def __init__(self, pool, state_key):
        self.pool, self.state_key = pool, state_key

    def __len__(self) -> int:
        return len(self.pool)

    def evaluate(self, batches):
        return "evaluate", batches, [
            self.pool.submit("evaluate", *self._put(states), s, cost=len(states))
            for states, s in batches]

    def expand(self, batches):
        return "expand", batches, [
            self.pool.submit("expand", *self._put(states), p, a, cost=len(states))
            for states, p, a in batches]

    def gather(self, pending):
        kind, batches, futs = pending
        got = self.pool.gather(futs)
        if kind == "evaluate":
            return got
        # Workers send back only the changed box of each child and its digests
        # (workers.evaluation.diff_patch, digests).
        return [[evaluation.rebuild_child(h, patch) for h, patch in zip(b[0], g, strict=True)]
                for b, g in zip(batches, got, strict=True)]

    def _put(self, states) -> tuple[list, list]:
        return self.pool.put([(self.state_key(h), h) for h in states])

    def end_round(self) -> None:
        self.pool.end_round()
