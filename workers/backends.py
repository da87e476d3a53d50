"""Where the coordinator's batches are computed: in this process, or on Ray workers.

A backend takes one round's batches, the evaluations (states and their settings) and
the expansions (states, poses and actions), with ``submit``; ``gather`` hands back their
answers: candidate rows per state for each evaluation batch, and the children
(``workers.evaluation.Child``: the state and the box its loading changed) for each
expansion batch. Both run ``workers.evaluation``, so a local answer and a distributed
one are the same code's.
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

    def submit(self, evals: list[tuple[list, Settings]],
               expands: list[tuple[list, np.ndarray, np.ndarray]]) -> tuple[list, list]:
        """Computes both at once; :meth:`gather` hands the answers back."""
        return (self.evaluate(evals) if evals else [],
                self.expand(expands) if expands else [])

    def evaluate(self, batches: list[tuple[list, Settings]]) -> list[list[np.ndarray]]:
        return [evaluation.evaluate_states(self.model, self.vturn, states, s)
                for states, s in batches]

    def expand(self, batches: list[tuple[list, np.ndarray, np.ndarray]]) -> list[list]:
        return [[evaluation.child_of(parent, h) for parent, h in
                 zip(states, evaluation.expand_states(self.model, states, p, a), strict=True)]
                for states, p, a in batches]

    def gather(self, pending):
        """``(k, rows, children)`` per batch index k, as :meth:`RayBackend.gather`."""
        rows, kids = pending
        for k in range(max(len(rows), len(kids))):
            yield (k, rows[k] if k < len(rows) else None, kids[k] if k < len(kids) else None)

    def end_round(self) -> None:
        pass


class RayBackend:
    """Batches sent to a :class:`workers.pool.WorkerPool`; states travel by reference.

    ``submit`` only submits (it returns the calls in flight); ``gather`` waits for
    them, so the coordinator can prepare one group of searches while the workers
    compute another's. A round's k-th evaluation batch and its k-th expansion batch go
    to a worker in one call (``EvaluationWorker.work``), so a round that holds both kinds
    costs one Ray call per batch pair, not two: a call costs the driver and the worker
    milliseconds each on a loaded two-core machine. ``state_key`` names a pile state by its content
    (``engine.cache.state_hash``): each worker holds the states it was sent lately by
    that name, and is sent those as their names (``workers.states``).
    """

    pipelined = True

    def __init__(self, pool, state_key):
        self.pool, self.state_key = pool, state_key

    def __len__(self) -> int:
        return len(self.pool)

    def submit(self, evals: list[tuple[list, Settings]],
               expands: list[tuple[list, np.ndarray, np.ndarray]]):
        """Sends the batches, paired into calls; returns what :meth:`gather` takes."""
        n = max(len(evals), len(expands))
        pairs = [(evals[i] if i < len(evals) else None, expands[i] if i < len(expands) else None)
                 for i in range(n)]
        self.pool.settle()
        futs = []
        for e, x in pairs:
            states = (list(e[0]) if e else []) + list(x[0] if x else [])
            for h in states:
                self.state_key(h)  # remembered on the state: what the worker holds it by
            # poses [K, 3] and actions [K, 4] as one [K, 7] float64 block of bytes: in-band,
            # where two arrays would be two of Ray's out-of-band buffers (~0.2 ms a call each)
            block = np.column_stack([x[1], x[2]]).astype(np.float64).tobytes() if x else None
            futs.append(self.pool.submit(
                "work", len(e[0]) if e else 0, _settings_bytes(e[1]) if e else None, block,
                states=states, cost=len(states), settle=False))
        return evals, expands, futs

    def gather(self, pending):
        """``(k, rows, children)`` per call, as each lands: the k-th evaluation batch's
        candidate rows per state and the k-th expansion batch's children, ``None`` where
        the call held no such batch. The coordinator stores a call's answers while the
        workers finish the round's others."""
        evals, expands, futs = pending
        for k, (rows, patches) in self.pool.as_completed(futs):
            # Workers send back only the changed box of each child and its digests
            # (workers.evaluation.diff_patch, digests).
            yield (k, None if rows is None else evaluation.unpack_rows(rows),
                   None if patches is None else
                   [evaluation.rebuild_child(h, patch) for h, patch in
                    zip(expands[k][0], evaluation.unpack_patches(patches), strict=True)])

    def end_round(self) -> None:
        self.pool.end_round()
