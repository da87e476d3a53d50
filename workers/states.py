"""Pile states on their way to a worker, which holds the ones it was sent lately.

A call's states travel as one pickle. A state is mostly its root map (a whole 180 ×
320 map, 230 kB) and a chain of boxes the loadings since changed
(``Heightfield.patched``), and the states of one search share its root (a closed-
loop search gets a new one each executed cycle): sent whole, every call would carry
the roots of its searches again. So each worker keeps the states it was sent, by
content hash, and a state it holds travels as its hash. A held state keeps its
ancestors in memory too, held or not.

The coordinator's side (:class:`StatePacker`, one per worker) decides what the
worker holds: a least-recently-sent list within ``HELD_BYTES``, and the keys it
drops from that list go with the call that drops them. The worker's side
(:class:`StateStore`) only does as told, so both sides agree on what is held
whatever the order in which a pickle makes its objects. A worker that lost its
store (Ray restarted it) meets a hash it does not hold and raises
:class:`StatesMissing`; the coordinator then starts that worker's list afresh
(``reset``) and sends the call again.
"""

from __future__ import annotations

import io
import pickle
from collections import OrderedDict

import numpy as np
from wlplan.models.heightfield import Heightfield, _Patched

# Per worker: what the held states' maps and boxes may take. A study's rounds touch a
# few hundred roots of 230 kB; beyond this the least recently sent go first.
HELD_BYTES = 128 << 20


class StatesMissing(RuntimeError):
    """A call named a state its worker does not hold (the worker was restarted)."""


class StatePacker:
    """The coordinator's record of what one worker holds, and the pickler of its calls."""

    def __init__(self, capacity_bytes: int = HELD_BYTES):
        self.capacity = capacity_bytes
        self._held: OrderedDict[str, int] = OrderedDict()  # key -> bytes, oldest first
        self._bytes = 0
        self.epoch = 0  # bumped by each reset: a call remembers the epoch it was packed in
        self._reset_due = False

    def reset(self) -> None:
        """Forget what the worker holds; the next call tells it to drop everything."""
        self._held.clear()
        self._bytes = 0
        self.epoch += 1
        self._reset_due = True

    def pack(self, states: list) -> tuple[bytes, tuple[str, ...], bool]:
        """(payload, keys the worker drops after unpacking it, whether it first drops all).

        ``states``: Heightfields; each state with a content hash that the worker holds
        goes as its hash, and each one it does not goes whole and is held from then on.
        """
        buf = io.BytesIO()
        pickler = _Pickler(buf, self)
        pickler.dump(tuple(states))
        reset, self._reset_due = self._reset_due, False
        return buf.getvalue(), tuple(pickler.evicted), reset

    def _add(self, key: str, nbytes: int, evicted: dict) -> None:
        self._held[key] = nbytes
        self._bytes += nbytes
        evicted.pop(key, None)  # dropped earlier in this call and sent again: kept
        while self._bytes > self.capacity and len(self._held) > 1:
            old, n = self._held.popitem(last=False)
            self._bytes -= n
            evicted[old] = None


class _Pickler(pickle.Pickler):
    """Protocol 5, in-band; a held state as its hash, a new one whole and registered."""

    def __init__(self, file, packer: StatePacker):
        super().__init__(file, protocol=5)
        self.packer = packer
        self.evicted: dict[str, None] = {}  # ordered set of keys dropped by this call

    def reducer_override(self, obj):
        if not isinstance(obj, Heightfield):
            return NotImplemented
        d = obj.__dict__
        key = d.get("_content_hash")
        if key is None:
            return NotImplemented
        packer = self.packer
        if key in packer._held:
            packer._held.move_to_end(key)
            return _held, (key,)
        digests = (key, d["_entry_digest"])
        if isinstance(obj, _Patched):
            r0, c0, box = d["_at"]
            packer._add(key, box.nbytes + 256, self.evicted)
            # the box in-band, as bytes (see ``_Patched.__reduce__``)
            return _patched_arrives, (d["_base"], r0, c0, box.tobytes(), box.shape,
                                      obj.origin, obj.cell, digests)
        packer._add(key, obj.z.nbytes + 256, self.evicted)
        return _whole_arrives, (obj.z, obj.origin, obj.cell, digests)


# The store a worker is unpacking into: set by StateStore.unpack around pickle.loads (a
# worker unpacks one call at a time).
_RECEIVING: StateStore | None = None


def _held(key: str) -> Heightfield:
    try:
        return _RECEIVING.held[key]
    except KeyError:
        raise StatesMissing(f"this worker holds no state {key}") from None


def _whole_arrives(z: np.ndarray, origin, cell, digests) -> Heightfield:
    z.flags.writeable = False
    hf = object.__new__(Heightfield)  # checked where it was made
    for name, value in (("z", z), ("origin", origin), ("cell", cell),
                        ("_content_hash", digests[0]), ("_entry_digest", digests[1])):
        object.__setattr__(hf, name, value)
    _RECEIVING.held[digests[0]] = hf
    return hf


def _patched_arrives(base, r0, c0, data, shape, origin, cell, digests) -> Heightfield:
    box = np.frombuffer(data, np.float32).reshape(shape)  # read-only: it views ``data``
    hf = _Patched._make(base, r0, c0, box, origin, cell, digests)
    _RECEIVING.held[digests[0]] = hf
    return hf


class StateStore:
    """A worker's held states, by content hash, as its :class:`StatePacker` says."""

    def __init__(self):
        self.held: dict[str, Heightfield] = {}

    def unpack(self, payload: bytes, evicted: tuple[str, ...] = (), reset: bool = False) -> list:
        """The states of ``StatePacker.pack``'s payload; then drops ``evicted``.

        Raises :class:`StatesMissing` for a hash this store does not hold.
        """
        global _RECEIVING
        if reset:
            self.held.clear()
        _RECEIVING = self
        try:
            states = list(pickle.loads(payload))
        finally:
            _RECEIVING = None
        for key in evicted:
            self.held.pop(key, None)
        return states

    @staticmethod
    def release(states: list) -> None:
        """Drop the heights a call made for its patched states: a held state keeps its
        base and box (a few kB), not a map of its own (230 kB) between calls."""
        for hf in states:
            if isinstance(hf, _Patched):
                hf.__dict__.pop("_z", None)
