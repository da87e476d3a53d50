"""Ray actors that evaluate whole batches with their own model copy and V-turn table.

One CPU each (``num_cpus=1``), pinned to a core where the OS allows, with
PyTorch and OpenCV held to one thread, so K actors use K cores without
oversubscription. Pile states arrive pickled with the call, and a state the worker
was sent lately as its content hash (``workers.states``).
"""

from __future__ import annotations

import os
import pickle
import threading
import time

import numpy as np
import ray
from wlplan.models.digest import state_digests
from wlplan.workers import evaluation
from wlplan.workers.states import StateStore

# Fault tolerance: a dead actor is restarted (without limit) and its in-flight
# calls are retried, so a killed worker costs time, never results.
_ACTOR_OPTIONS = dict(num_cpus=1, max_restarts=-1, max_task_retries=3)


def _pin(index: int) -> int | None:
    """Pin this process to one core (Linux); returns the core or None where unsupported."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    core = cores[index % len(cores)]
    try:
        os.sched_setaffinity(0, {core})
    except OSError:
        return None
    return core


# What a busy worker's heap may hold free before a call ends with a trim, and how long a
# worker waits without a call before it trims whatever is free (_trim_when_idle).
_BUSY_KEEP_BYTES = 1 << 30
_IDLE_S = 1.0


def _release_memory(min_interval_s: float = 1.0, keep_free_bytes: int = _BUSY_KEEP_BYTES) -> bool:
    """Hand freed heap back to the OS if more than ``keep_free_bytes`` of it is free
    (glibc only; a no-op elsewhere); looks at most once per ``min_interval_s``. Returns
    whether it trimmed.

    A batch's Φ/ψ activations and its piles are freed after each call, but glibc
    keeps the pages in its arenas, and the next batches use them again: a trim hands
    them back and the next batch faults them in anew, which costs a worker trimmed
    after every second's calls about a seventh of its CPU (docs/engine.md). So a busy
    worker trims only past ``_BUSY_KEEP_BYTES`` (1 GB) free (after an unusually large batch),
    and an idle one everything (:func:`_trim_when_idle`). Without ``mallinfo2``
    (glibc before 2.33) nothing is trimmed.
    """
    global _LIBC, _LAST_TRIM
    if _LIBC is None:
        _LIBC = _load_libc()
    now = time.monotonic()
    if not _LIBC or now - _LAST_TRIM < min_interval_s:
        return False
    _LAST_TRIM = now
    if _LIBC.mallinfo2().fordblks <= keep_free_bytes:
        return False
    _LIBC.malloc_trim(0)
    return True


def _trim_when_idle(worker, idle_s: float = _IDLE_S) -> None:
    """A worker's trimming thread: once no call has run for ``idle_s``, one trim of what
    its heap holds free, so its memory follows its work without a busy worker faulting
    its pages back in. ``worker``: anything with ``idle_since`` (monotonic seconds, or
    None while a call runs or after this thread trimmed) and a ``trims`` count."""
    while True:
        time.sleep(idle_s / 2)
        since = worker.idle_since
        if since is not None and time.monotonic() - since >= idle_s:
            worker.idle_since = None  # once per idle spell
            worker.trims += _release_memory(min_interval_s=0.0, keep_free_bytes=16 << 20)


def _load_libc():
    """glibc with ``mallinfo2`` (2.33 and later) typed for its struct, or False."""
    import ctypes

    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in (
            "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
            "uordblks", "fordblks", "keepcost")]

    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallinfo2.restype = MallInfo2
        libc.malloc_trim  # noqa: B018 - raises AttributeError where it is missing
    except (OSError, AttributeError):
        return False
    return libc


_LAST_TRIM = float("-inf")
_LIBC = None


@ray.remote(**_ACTOR_OPTIONS)
class EvaluationWorker:
    """Holds a world model and a V-turn table; answers a round's batches (``work``)."""

    def __init__(self, model, vturn, index: int, pin: bool = True):
        # model and vturn arrive through the object store (Ray resolves the references):
        # every worker gets its own copy, on whatever node it runs, with no shared paths.
        # The shipped neural model comes as its handle and is loaded here, from this
        # node's installation (models.neural_files: the coordinator needs no torch).
        self.core = _pin(index) if pin else None
        import sys

        import cv2
        from wlplan.models.neural_files import NeuralModelHandle

        if isinstance(model, NeuralModelHandle):
            model = model.load()

        cv2.setNumThreads(1)
        # One thread per worker: the parallelism is one worker per core. The neural world
        # model brings torch with it (unpickled before this runs); a model without it (the
        # simulator oracle) does not pay ~2 s for importing torch.
        if "torch" in sys.modules:
            from wlplan.models.neural import keep_heap_pages

            sys.modules["torch"].set_num_threads(1)
            keep_heap_pages()
        self.model, self.vturn = model, vturn
        self.calls = 0  # work calls answered
        self.trims = 0  # heap trims (_release_memory)
        self.idle_since: float | None = time.monotonic()  # no call since (_trim_when_idle)
        threading.Thread(target=_trim_when_idle, args=(self,), daemon=True,
                         name="wlplan-trim").start()
        self.rows = 0
        self.busy_s = 0.0  # time spent evaluating, for the job's utilisation figure
        self.fetch_s = 0.0  # time spent unpacking the pile states its calls were sent
        self.cpu_s = 0.0  # this process's CPU time while evaluating (busy_s less the waits)
        self._known_settings: dict[bytes, object] = {}
        self.store = StateStore()  # the states this worker was sent lately, by content hash
        self.peer_stores: dict[int, StateStore] = {}  # the same, sent by each peer worker
        self.assists = 0  # work calls from peers (workers.backends.AssistedBackend)

    def _states(self, payload: bytes, evicted: tuple, reset: bool, store: StateStore) -> list:
        """The batch's pile states (``workers.states``: those ``store`` holds came as
        their hashes)."""
        t0 = time.perf_counter()
        states = store.unpack(payload, evicted, reset)
        self.fetch_s += time.perf_counter() - t0
        return states

    def _settings(self, settings: bytes):
        """Settings from their pickle (``workers.backends``), unpickled once per distinct
        one."""
        known = self._known_settings.get(settings)
        if known is None:
            known = self._known_settings[settings] = pickle.loads(settings)
        return known

    def work(self, payload: bytes, evicted: tuple, reset: bool, n_eval: int,
             settings: bytes | None, block: bytes | None, peer: int | None = None) -> tuple:
        """One round's evaluation batch and expansion batch for this worker, in one call.

        The states are ``payload``, ``evicted`` and ``reset`` of
        ``workers.states.StatePacker.pack``: the first ``n_eval`` are evaluated with
        ``settings`` (pickled), answered with candidate rows per state
        (``evaluation.pack_rows``); the rest are expanded with ``block``, the bytes of
        poses [K, 3] and actions [K, 4] side by side, one [K, 7] float64 array
        (``workers.backends``), answered with each child's patch
        (``evaluation.pack_patches``). Returns (rows, patches), ``None`` for a part not
        asked for. ``peer``: the worker that sent the call, when it is not the
        coordinator (``workers.backends.AssistedBackend``); what each sender holds here is
        its own (``workers.states``: the sender decides what its receiver holds).
        """
        self.idle_since = None
        if peer is None:
            store = self.store
        else:
            store = self.peer_stores.setdefault(peer, StateStore())
            self.assists += 1
        states = self._states(payload, evicted, reset, store)
        rows = self._evaluate(states[:n_eval], settings) if settings is not None else None
        patches = self._expand(states[n_eval:], block) if block is not None else None
        store.release(states)
        del states
        self.calls += 1
        self.trims += _release_memory()
        self.idle_since = time.monotonic()
        return rows, patches

    def _evaluate(self, states: list, settings: bytes) -> tuple:
        settings = self._settings(settings)
        t0, c0 = time.perf_counter(), time.process_time()
        out = evaluation.evaluate_states(self.model, self.vturn, states, settings)
        self.busy_s += time.perf_counter() - t0
        self.cpu_s += time.process_time() - c0
        self.rows += sum(len(r) for r in out)
        return evaluation.pack_rows(out)

    def _expand(self, states: list, block: bytes) -> tuple:
        block = np.frombuffer(block, np.float64).reshape(-1, 7)
        poses, a_load = block[:, :3], block[:, 3:]
        t0, c0 = time.perf_counter(), time.process_time()
        out = evaluation.expand_states(self.model, states, poses, a_load)
        self.busy_s += time.perf_counter() - t0
        self.cpu_s += time.process_time() - c0
        # Each child as the box the loading changed, with its content hash and checksum
        # made here, in parallel with the other workers, not in the coordinator.
        patches = [(*evaluation.diff_patch(p.z, h.z), state_digests(h))
                   for p, h in zip(states, out, strict=True)]
        return evaluation.pack_patches(patches)

    def call(self, fn, *args):
        """``fn(model, vturn, *args)`` with this worker's model and table: the job's other
        work once its searches are planned (the engine's ``engine.finish.finish``)."""
        return fn(self.model, self.vturn, *args)

    def stream(self, fn, *args):
        """``fn(model, vturn, *args)``, a generator of ``(rows, waited_s, item)``, run
        here: yields each ``item`` to the caller as it comes (a Ray streaming generator),
        ``rows`` (predictions this process computed) counted into this worker's figures,
        its time into ``busy_s`` (less ``waited_s``, spent waiting for peers) and
        ``cpu_s`` (the engine's ``engine.shards.plan_piles``: whole piles' searches, for
        minutes). No trim while it runs: its job graph frees and
        reuses its heap all along (the whole study's calls, trimmed past 1 GB free,
        trimmed 68 and 120 times), and a worker's peak is its high-water mark however
        often it trims; the idle trim follows the call."""
        self.idle_since = None
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            for rows, waited_s, item in fn(self.model, self.vturn, *args):
                self.rows += rows
                self.busy_s += time.perf_counter() - t0 - waited_s
                self.cpu_s += time.process_time() - c0
                yield item
                t0, c0 = time.perf_counter(), time.process_time()
        finally:
            self.calls += 1
            self.idle_since = time.monotonic()

    def info(self) -> dict:
        ctx = ray.get_runtime_context()
        return {"node_id": ctx.get_node_id(), "pid": os.getpid(), "core": self.core,
                "calls": self.calls, "assists": self.assists, "trims": self.trims,
                "rows": self.rows,
                "busy_s": round(self.busy_s, 3), "cpu_s": round(self.cpu_s, 3),
                "fetch_s": round(self.fetch_s, 3), "held": len(self.store.held),
                "model": self.model.identity}

