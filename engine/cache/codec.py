"""How the cache compresses pile states: Blosc LZ4 with byte shuffle, lossless, one thread.

A pile map is mostly flat ground: a state packs ~4.6× smaller in 0.1 ms and unpacks in
0.03 ms. The memory cache holds states packed once its budget is full (the same
budget then holds ~4× the states, and a read that would go to disk, ≈ 1.2–2 ms through
Zarr, stays in memory); the store writes them with the same codec.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Packed:
    """A pile state's heights, compressed."""

    data: bytes
    shape: tuple
    dtype: str

    @property
    def nbytes(self) -> int:
        return len(self.data)


def single_threaded_blosc() -> None:
    """Blosc in this process on one thread. With one thread per core (its default) the
    cache's compression competes with the workers for the cores they are pinned to
    (job graph 36.0–36.5 s on one thread against 37.3–41.2 s on two, interleaved runs
    of a 12-search job)."""
    try:
        import numcodecs.blosc

        numcodecs.blosc.set_nthreads(1)
    except (ImportError, AttributeError):
        pass


def store_codec():
    """The Zarr codec of stored pile states: the memory cache's Blosc LZ4 + byte shuffle."""
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")


def pack(a: np.ndarray) -> Packed | np.ndarray:
    """``a`` compressed (as it is where numcodecs is missing)."""
    codec = _codec()
    if not codec:
        return a
    return Packed(bytes(codec.encode(a)), a.shape, a.dtype.str)


def unpack(v) -> np.ndarray:
    """Inverse of :func:`pack`, bit for bit."""
    if not isinstance(v, Packed):
        return v
    return np.frombuffer(_codec().decode(v.data), dtype=np.dtype(v.dtype)).reshape(v.shape)


def _codec():
    global _CODEC
    if _CODEC is None:
        single_threaded_blosc()
        try:
            from numcodecs import Blosc

            _CODEC = Blosc(cname="lz4", clevel=5, shuffle=Blosc.SHUFFLE)
        except ImportError:  # numcodecs comes with zarr; without it states stay as they are
            _CODEC = False
    return _CODEC


_CODEC = None
