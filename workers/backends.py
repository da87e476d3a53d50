"""Where the coordinator's batches are computed: in this process, or on Ray workers.

A backend takes the batches of one round (``evaluate``: states and their settings;
``expand``: states, poses and actions), computes or submits them, and ``gather`` hands
back their answers, candidate rows per state or the children
(``workers.evaluation.Child``: the state and the box its loading changed). Both run
``workers.evaluation``, so a local answer and a distributed one are the same code's.
"""

from __future__ import annotations

import functools
import pickle

import numpy as np
from wlplan.models.candidates import Settings
from wlplan.workers import evaluation


@functools.lru_cache(maxsize=64)
def _settings_bytes(settings: Settings) -> bytes:
    """``settings`` pickled once: Ray pickles a dataclass argument anew on every call
    (~0.2 ms), bytes go as they are; the actor unpickles each distinct one once."""
    return pickle.dumps(settings)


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
        states = self._put([b[0] for b in batches])
        self.pool.settle()
        return "evaluate", batches, [
            self.pool.submit("evaluate", refs, picks, _settings_bytes(s), cost=len(picks),
                             settle=False)
            for (refs, picks), (_, s) in zip(states, batches, strict=True)]

    def expand(self, batches):
        states = self._put([b[0] for b in batches])
        self.pool.settle()
        # poses [K, 3] and actions [K, 4] as one [K, 7] float64 block of bytes: in-band,
        # where two arrays would be two of Ray's out-of-band buffers (~0.2 ms a call each)
        return "expand", batches, [
            self.pool.submit("expand", refs, picks,
                             np.column_stack([p, a]).astype(np.float64).tobytes(),
                             cost=len(picks), settle=False)
            for (refs, picks), (_, p, a) in zip(states, batches, strict=True)]

    def gather(self, pending):
        kind, batches, futs = pending
        got = self.pool.gather(futs)
        if kind == "evaluate":
            return [evaluation.unpack_rows(g) for g in got]
        # Workers send back only the changed box of each child and its digests
        # (workers.evaluation.diff_patch, digests).
        return [[evaluation.rebuild_child(h, patch)
                 for h, patch in zip(b[0], evaluation.unpack_patches(g), strict=True)]
                for b, g in zip(batches, got, strict=True)]

    def _put(self, batches: list[list]) -> list[tuple[list, list]]:
        """(bundle references, picks) per batch of states, each batch's new states put as
        one bundle (``WorkerPool.put_batches``)."""
        return self.pool.put_batches([[(self.state_key(h), h) for h in states]
                                      for states in batches])

    def end_round(self) -> None:
        self.pool.end_round()
