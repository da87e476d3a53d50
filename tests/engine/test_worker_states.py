"""What a worker holds of the states it was sent (workers.states), without Ray and with it."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from wlplan.engine.cache import state_hash
from wlplan.models.pile import reference_pile
from wlplan.workers.states import StatePacker, StatesMissing, StateStore


def _chain(root, n, seed):
    """n states, each the one before with a box changed (as a search's children are)."""
    rng = np.random.default_rng(seed)
    out, hf = [], root
    for _ in range(n):
        r0, c0 = (int(v) for v in rng.integers(20, 120, 2))
        hf = hf.patched(r0, c0, rng.uniform(0, 2, (12, 9)).astype(np.float32))
        state_hash(hf)
        out.append(hf)
    return out


def test_a_state_sent_before_travels_as_its_hash_and_arrives_the_same():
    root = reference_pile(0)
    state_hash(root)
    states = _chain(root, 5, 0)
    packer, store = StatePacker(), StateStore()
    first, evicted, reset = packer.pack(states)
    assert evicted == () and not reset
    got = store.unpack(first, evicted, reset)
    assert [state_hash(g) for g in got] == [state_hash(s) for s in states]
    assert all(np.array_equal(g.z, s.z) for g, s in zip(got, states, strict=True))
    assert len(first) > root.z.nbytes  # the root map went whole, once
    # the same states again, and a child of the last: only hashes and one box travel
    child = _chain(states[-1], 1, 1)
    again, evicted, reset = packer.pack(states + child)
    assert len(again) < 4_000
    got = store.unpack(again, evicted, reset)
    assert np.array_equal(got[-1].z, child[0].z)
    assert state_hash(got[-1]) == state_hash(child[0])
    assert got[0] is store.held[state_hash(states[0])]
    # a call's made heights are dropped afterwards: held states keep their boxes only
    StateStore.release(got)
    assert all("_z" not in g.__dict__ for g in got)
    assert np.array_equal(got[2].z, states[2].z)


def test_both_sides_agree_on_what_is_held_when_the_capacity_drops_states():
    roots = [reference_pile(s) for s in range(4)]
    for r in roots:
        state_hash(r)
    packer = StatePacker(capacity_bytes=2 * roots[0].z.nbytes + 20_000)
    store = StateStore()
    rng = np.random.default_rng(3)
    chains = [_chain(r, 6, i) for i, r in enumerate(roots)]
    for _ in range(40):
        batch = [chains[int(i)][int(j)] for i, j in rng.integers(0, [4, 6], (5, 2))]
        got = store.unpack(*packer.pack(batch))
        assert all(np.array_equal(g.z, b.z) for g, b in zip(got, batch, strict=True))
        StateStore.release(got)
        assert set(store.held) == set(packer._held)
    assert packer._bytes <= packer.capacity


def test_a_worker_that_lost_its_store_says_so_and_a_reset_sends_everything_again():
    root = reference_pile(1)
    state_hash(root)
    states = _chain(root, 3, 4)
    packer = StatePacker()
    StateStore().unpack(*packer.pack(states))
    fresh = StateStore()  # a restarted worker
    with pytest.raises(StatesMissing, match="holds no state"):
        fresh.unpack(*packer.pack(states))
    packer.reset()
    payload, evicted, reset = packer.pack(states)
    assert reset and len(payload) > root.z.nbytes
    got = fresh.unpack(payload, evicted, reset)
    assert all(np.array_equal(g.z, s.z) for g, s in zip(got, states, strict=True))
    assert not packer.pack(states)[2]  # the reset is told once


def test_a_state_without_a_hash_travels_whole_and_is_not_held():
    root = reference_pile(2)
    payload, _, _ = StatePacker().pack([root])
    store = StateStore()
    (got,) = store.unpack(payload)
    assert np.array_equal(got.z, root.z) and store.held == {}
    assert pickle.loads(pickle.dumps(got)).z.shape == root.z.shape
