"""Content digests: one SHA-256 recipe for every key that names what an answer depends on,
and one XXH3-128 recipe for the bulk data a state or an entry is.

A digest feeds its parts to SHA-256 in order: text as UTF-8, arrays as their C-order
bytes. A *spec* (a JSON-ready dict: a search's settings, a V-turn table's parameters)
is first written as canonical JSON (sorted keys, strict numbers), so equal specs give
equal digests whatever order their keys were built in.

A pile state's content hash and the checksum an entry is stored with are XXH3-128
(32 hex digits) of the bytes, then a repr of what the bytes mean: a state is a whole
map (230 kB for 180 × 320 cells), hashed for every child a search makes, and XXH3
reads it in 7 µs where SHA-256 takes 170 µs. Both name data this system made itself,
and guard a store against a damaged file, not against an adversary; a 128-bit hash
makes a chance collision between two of a job's states negligible. These live here,
below the workers: a worker that makes a child state hashes it where it is made, and
the coordinator does not.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import xxhash


def digest(*parts) -> str:
    """Hex SHA-256 of ``parts`` (str, bytes or arrays) fed in order."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, str):
            part = part.encode()
        h.update(part if isinstance(part, bytes) else np.ascontiguousarray(part))
    return h.hexdigest()


def spec_digest(spec: dict) -> str:
    """:func:`digest` of ``spec`` as canonical JSON; a NaN or inf in it is a ValueError."""
    return digest(json.dumps(spec, sort_keys=True, allow_nan=False, default=str))


def state_hash(hf) -> str:
    """Content hash of a pile state: its heights' bytes, shape, origin and cell size.

    Remembered on the state: a Heightfield's heights are read-only, and the
    coordinator asks for the same state's hash several times per round.
    """
    known = getattr(hf, "__dict__", {}).get("_content_hash")
    if known is not None:
        return known
    return state_digests(hf)[0]


def state_digests(hf, base=None) -> tuple[str, str]:
    """(state hash, entry checksum) of ``hf`` from ``base``, an XXH3-128 already fed its
    heights' bytes (by default: fed them here).

    Both start with the heights' bytes, so one pass over them serves both. The
    checksum equals ``checksum(hf.z)``. A read-only state remembers both
    (:func:`remember_digests`).
    """
    z = hf.z
    if base is None:
        base = xxhash.xxh3_128(np.ascontiguousarray(z))
    key = base.copy()
    key.update(repr((z.shape, hf.origin, hf.cell)).encode())
    out = key.hexdigest(), finish_checksum(base, z)
    if not z.flags.writeable:
        remember_digests(hf, out)
    return out


def remember_digests(hf, digests: tuple[str, str]) -> None:
    """Attach (state hash, entry checksum) to ``hf``, a state with read-only heights whose
    digests were computed elsewhere (by the worker that made it: the same bytes)."""
    object.__setattr__(hf, "_content_hash", digests[0])
    object.__setattr__(hf, "_entry_digest", digests[1])


def state_checksum(hf) -> str:
    """``checksum(hf.z)``, remembered beside the state hash (see :func:`state_digests`)."""
    known = getattr(hf, "__dict__", {}).get("_entry_digest")
    if known is not None:
        return known
    return state_digests(hf)[1]


def checksum(data: np.ndarray) -> str:
    """The checksum an entry is stored with: XXH3-128 of its bytes, dtype and shape."""
    base = xxhash.xxh3_128(np.ascontiguousarray(data))
    return finish_checksum(base, data)


def finish_checksum(base, data: np.ndarray) -> str:
    """:func:`checksum` from ``base``, an XXH3-128 already fed ``data``'s bytes (consumed)."""
    base.update(repr((data.dtype.str, data.shape)).encode())
    return base.hexdigest()
