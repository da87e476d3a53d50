"""Pile states a worker keeps between calls, and the coordinator's copy of which.

A state travels as its parent and the box its loading changed
(``models.heightfield.Heightfield.patched``), so a batch pickled from scratch holds
every state's whole ancestry: the pile's map and a box per loading since. A search's
states share that ancestry, and every batch sent it again (a twentieth of the study:
1,126 batches, 1.05 GB, two thirds of it ancestors sent before). So each worker keeps
the last :data:`CAPACITY` states it received, and the coordinator keeps the same list
for each worker: a state the worker holds is pickled as its content hash, and the
worker puts its own copy in its place.

The two lists stay equal because both apply the same sequence of updates: the
coordinator records, while it pickles a batch, every state it meets (held or not) in
that order, sends the sequence with the batch, and both move those states to the end
of their list and drop from its front down to :data:`CAPACITY`. A worker's calls run
in the order they were sent. Where a worker lacks a state it is sent as a hash of (a
restarted worker starts empty), it answers :class:`MissingStates` and the
coordinator sends the batch again in full.
"""

from __future__ import annotations

import io
import pickle
from collections import OrderedDict

from wlplan.models.heightfield import Heightfield

CAPACITY = 512  # states per worker (their maps, once read: ~230 KB each)


class MissingStates(Exception):
    """A batch named states its worker does not hold (it restarted, say)."""


class StateStore:
    """The last :data:`CAPACITY` states by content hash, least recently used first.

    A worker's holds the states; the coordinator's copy of it for that worker holds
    only the hashes (``None`` values)."""

    def __init__(self, capacity: int = CAPACITY):
        self.capacity = capacity
        self._lru: OrderedDict[str, Heightfield | None] = OrderedDict()

    def __contains__(self, key: str) -> bool:
        return key in self._lru

    def __len__(self) -> int:
        return len(self._lru)

    def get(self, key: str) -> Heightfield | None:
        return self._lru.get(key)

    def clear(self) -> None:
        self._lru.clear()

    def apply(self, order: list[str], found: dict[str, Heightfield] | None = None) -> None:
        """Move the states ``order`` names to the end, in that order (``found``: the ones
        new to this store, where it holds states), then drop down to the capacity."""
        lru = self._lru
        for key in order:
            if key in lru:
                lru.move_to_end(key)
            elif found is None:
                lru[key] = None
            elif key in found:
                lru[key] = found[key]
        while len(lru) > self.capacity:
            lru.popitem(last=False)


class _Packer(pickle.Pickler):
    def __init__(self, f, held: StateStore, order: list[str]):
        super().__init__(f, protocol=5)
        self.held, self.order = held, order

    def persistent_id(self, obj):
        if isinstance(obj, Heightfield):
            key = obj.__dict__.get("_content_hash")
            if key is not None:
                self.order.append(key)
                if key in self.held:
                    return key
        return None


def pack_states(states: list[Heightfield], held: StateStore) -> tuple[bytes, list[str]]:
    """``states`` pickled for the worker whose store ``held`` copies, and the sequence of
    states met (both stores' update); ``held`` is updated. A state without a content
    hash goes whole."""
    f, order = io.BytesIO(), []
    _Packer(f, held, order).dump(tuple(states))
    held.apply(order)
    return f.getvalue(), order


class _Unpacker(pickle.Unpickler):
    def __init__(self, f, store: StateStore):
        super().__init__(f)
        self.store = store

    def persistent_load(self, key):
        hf = self.store.get(key)
        if hf is None:
            raise MissingStates(key)
        return hf


def unpack_states(data: bytes, order: list[str], store: StateStore) -> list[Heightfield]:
    """Inverse of :func:`pack_states` on the worker: the states, each held one in place
    of its hash; ``store`` is updated as the coordinator's copy was. MissingStates where
    it lacks one (and ``store`` is left as it was)."""
    states = list(_Unpacker(io.BytesIO(data), store).load())
    found: dict[str, Heightfield] = {}
    for hf in states:  # each state and the ancestors it brought along
        node = hf
        while isinstance(node, Heightfield):
            key = node.__dict__.get("_content_hash")
            if key is None or key in found or store.get(key) is node:
                break
            found[key] = node
            node = node.__dict__.get("_base")
    # (a state the walk does not reach stays out of this store; where the coordinator's
    # copy names it later, the worker answers MissingStates and the batch goes in full)
    store.apply(order, found)
    return states
