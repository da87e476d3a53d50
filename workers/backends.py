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


def _pairs(evals: list, expands: list) -> list[tuple]:
    """A round's k-th evaluation batch and k-th expansion batch side by side, ``None``
    where a kind has fewer batches: one ``EvaluationWorker.work`` call each."""
    n = max(len(evals), len(expands))
    return [(evals[k] if k < len(evals) else None, expands[k] if k < len(expands) else None)
            for k in range(n)]


def _work_args(e, x, state_key) -> tuple[list, tuple]:
    """(states, the other arguments of ``EvaluationWorker.work``) for a call of
    evaluation batch ``e`` and expansion batch ``x`` (either None); ``state_key`` names
    each state by its content, what its receiver holds it by."""
    states = (list(e[0]) if e else []) + list(x[0] if x else [])
    for h in states:
        state_key(h)  # remembered on the state
    # poses [K, 3] and actions [K, 4] as one [K, 7] float64 block of bytes: in-band,
    # where two arrays would be two of Ray's out-of-band buffers (~0.2 ms a call each)
    block = np.column_stack([x[1], x[2]]).astype(np.float64).tobytes() if x else None
    return states, (len(e[0]) if e else 0, _settings_bytes(e[1]) if e else None, block)


def _answers(x, rows, patches) -> tuple:
    """A ``work`` call's answer as (candidate rows per state, children), ``None`` where
    the call held no such batch: workers send back only the changed box of each child
    and its digests (``evaluation.diff_patch``), rebuilt on ``x``'s parents here."""
    return (None if rows is None else evaluation.unpack_rows(rows),
            None if patches is None else
            [evaluation.rebuild_child(h, patch) for h, patch in
             zip(x[0], evaluation.unpack_patches(patches), strict=True)])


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


class AssistedBackend(LocalBackend):
    """Batches computed in this process, shared with idle peers when there are any.

    A worker planning whole piles (``engine.shards.plan_piles``) computes its job graph's
    batches itself; once its peers have finished theirs (``helpers()``: (index, actor
    handle) of each, asked between rounds, ``workers.dealer.Hand.helpers``), each round's
    batch pairs are dealt over this process and them: a peer's go first, as
    ``EvaluationWorker.work`` calls (the protocol of :class:`RayBackend`, states by
    reference), this process computes its own meanwhile and then gathers theirs. A peer
    whose call fails (it died, or restarted and lost the states it held) is reported to
    ``lost(index)`` and its batches are computed here. ``me``: this worker's index, what
    its peers hold its states by.

    Counters: ``rows``, the candidate rows computed in this process; ``assisted``, batch
    pairs computed by peers; ``waited_s``, seconds spent waiting for them.
    """

    def __init__(self, model, vturn, *, state_key, helpers, lost, me: int):
        super().__init__(model, vturn)
        self.state_key, self._helpers, self._lost, self.me = state_key, helpers, lost, me
        self.peers: list[tuple[int, object]] = []  # this round's helpers
        self._packers: dict[int, object] = {}
        self.rows = 0
        self.assisted = 0
        self.waited_s = 0.0

    def __len__(self) -> int:
        return 1 + len(self.peers)

    def end_round(self) -> None:
        """Between rounds: the peers the next round's batches are cut for."""
        self.peers = self._helpers()

    def evaluate(self, batches):
        out = super().evaluate(batches)
        self.rows += sum(len(r) for rows in out for r in rows)
        return out

    def submit(self, evals, expands):
        if not self.peers:
            return super().submit(evals, expands)
        from wlplan.workers.states import StatePacker

        pairs = _pairs(evals, expands)
        slots = 1 + len(self.peers)
        sent = []  # (k, peer index, call)
        for k, (e, x) in enumerate(pairs):
            if k % slots == 0:
                continue  # computed here, below
            i, actor = self.peers[k % slots - 1]
            states, args = _work_args(e, x, self.state_key)
            packer = self._packers.get(i)
            if packer is None:  # the peer first drops what an earlier run of this
                packer = self._packers[i] = StatePacker()  # worker had it hold
                packer.reset()
            sent.append((k, i, actor.work.remote(*packer.pack(states), *args, self.me)))
        local = {k: (self.evaluate([e])[0] if e else None, self.expand([x])[0] if x else None)
                 for k, (e, x) in enumerate(pairs) if k % slots == 0}
        return pairs, local, sent

    def gather(self, pending):
        if len(pending) == 2:  # computed here alone (LocalBackend.submit)
            yield from super().gather(pending)
            return
        import time

        import ray

        pairs, local, sent = pending
        for k, (rows, kids) in local.items():
            yield k, rows, kids
        for k, i, call in sent:
            e, x = pairs[k]
            t0 = time.perf_counter()
            try:
                answer = ray.get(call)
            except Exception:  # noqa: BLE001 - any failure of a peer: compute it here
                self.waited_s += time.perf_counter() - t0
                self._lost(i)
                self.peers = [p for p in self.peers if p[0] != i]
                yield k, self.evaluate([e])[0] if e else None, self.expand([x])[0] if x else None
                continue
            self.waited_s += time.perf_counter() - t0
            self.assisted += 1
            yield (k, *_answers(x, *answer))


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
        self.pool.settle()
        futs = []
        for e, x in _pairs(evals, expands):
            states, args = _work_args(e, x, self.state_key)
            futs.append(self.pool.submit("work", *args, states=states, cost=len(states),
                                         settle=False))
        return expands, futs

    def gather(self, pending):
        """``(k, rows, children)`` per call, as each lands: the k-th evaluation batch's
        candidate rows per state and the k-th expansion batch's children, ``None`` where
        the call held no such batch. The coordinator stores a call's answers while the
        workers finish the round's others."""
        expands, futs = pending
        for k, answer in self.pool.as_completed(futs):
            yield (k, *_answers(expands[k] if k < len(expands) else None, *answer))

    def end_round(self) -> None:
        self.pool.end_round()
