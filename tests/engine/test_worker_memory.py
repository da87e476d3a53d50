"""When a worker hands its freed heap back to the OS (workers.actor._release_memory)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from wlplan.workers import actor


def _resident_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.fixture
def libc(monkeypatch):
    lib = actor._load_libc()
    if not lib:
        pytest.skip("needs glibc with mallinfo2")
    monkeypatch.setattr(actor, "_LIBC", lib)
    monkeypatch.setattr(actor, "_LAST_TRIM", float("-inf"))
    return lib


def test_the_heap_is_trimmed_only_above_what_it_may_keep_free_and_at_most_once_a_second(libc):
    # 192 MB in 64 kB arrays (below the mmap threshold: on the heap), every other one
    # freed: ~96 MB free inside the heap, where no free() can give it back by itself
    chunks = [np.ones(8192) for _ in range(3072)]
    del chunks[::2]
    free = libc.mallinfo2().fordblks
    assert free > 80 << 20
    assert not actor._release_memory(min_interval_s=0.0, keep_free_bytes=free + (64 << 20))
    before = _resident_bytes()
    assert actor._release_memory(min_interval_s=0.0, keep_free_bytes=16 << 20)
    assert _resident_bytes() < before - (64 << 20)  # the free pages went back to the OS
    # within the interval it does not look again, whatever is free
    assert not actor._release_memory(min_interval_s=60.0, keep_free_bytes=0)
    assert sum(float(c[0]) for c in chunks) == len(chunks)  # what stayed in use is intact


def test_an_idle_worker_trims_once_per_idle_spell_and_a_busy_one_not_at_all(libc):
    import threading
    import time
    from types import SimpleNamespace

    chunks = [np.ones(8192) for _ in range(3072)]
    del chunks[::2]  # ~96 MB free inside the heap
    worker = SimpleNamespace(idle_since=None, trims=0)  # a call is running
    threading.Thread(target=actor._trim_when_idle, args=(worker, 0.1), daemon=True).start()
    time.sleep(0.5)
    assert worker.trims == 0  # busy: nothing, however much is free
    worker.idle_since = time.monotonic()  # the call ended
    time.sleep(0.5)
    assert worker.trims == 1 and worker.idle_since is None  # one trim, then it waits
    time.sleep(0.3)
    assert worker.trims == 1
    assert sum(float(c[0]) for c in chunks) == len(chunks)
