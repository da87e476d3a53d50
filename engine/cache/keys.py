"""Cache keys and entry checksums: SHA-256 digests (``models.digest``) of what an answer
depends on, and of what is stored.

An evaluation's key covers the pile state, the world model's identity, the V-turn
table's hash and the evaluation settings; an expansion's, the state, the pose, the
action and the model. So shared subtrees, a chosen child's rollout reused next cycle,
transposed action orders and whole depth sweeps all land on the same entries.
"""

from __future__ import annotations

import hashlib

import numpy as np
from wlplan.models.candidates import Settings
from wlplan.models.digest import digest

CACHE_FORMAT = "wlplan-cache-1"  # part of every key, and the store's format attribute


def state_hash(hf) -> str:
    """Content hash of a pile state: its heights' bytes, shape, origin and cell size.

    Remembered on the state: a Heightfield's heights are read-only, and the
    coordinator asks for the same state's hash several times per round.
    """
    known = getattr(hf, "__dict__", {}).get("_content_hash")
    if known is not None:
        return known
    return state_digests(hf, hashlib.sha256(np.ascontiguousarray(hf.z)))[0]


def state_digests(hf, base) -> tuple[str, str]:
    """(state hash, entry checksum) of ``hf`` from ``base``, a SHA-256 already fed its
    heights' bytes.

    Both start with the heights' bytes, so one pass over them serves both: the driver
    hashes every new pile state once for its key and once more for the checksum it is
    stored with (~0.3 ms each), and on a 2-core machine its CPU is the workers'. The
    checksum equals ``checksum(hf.z)``.
    """
    z = hf.z
    key = base.copy()
    key.update(repr((z.shape, hf.origin, hf.cell)).encode())
    out = key.hexdigest(), finish_checksum(base, z)
    if not z.flags.writeable:
        object.__setattr__(hf, "_content_hash", out[0])
        object.__setattr__(hf, "_entry_digest", out[1])
    return out


def state_checksum(hf) -> str:
    """``checksum(hf.z)``, remembered beside the state hash (see :func:`state_digests`)."""
    known = getattr(hf, "__dict__", {}).get("_entry_digest")
    if known is not None:
        return known
    return state_digests(hf, hashlib.sha256(np.ascontiguousarray(hf.z)))[1]


def checksum(data: np.ndarray) -> str:
    """The checksum an entry is stored with: SHA-256 of its bytes, dtype and shape."""
    return digest(data, repr((data.dtype.str, data.shape)))


def finish_checksum(base, data: np.ndarray) -> str:
    """:func:`checksum` from ``base``, a SHA-256 already fed ``data``'s bytes (consumed)."""
    base.update(repr((data.dtype.str, data.shape)).encode())
    return base.hexdigest()


def eval_key(state: str, model_id: str, vturn_id: str, settings: Settings) -> str:
    return digest(repr((CACHE_FORMAT, "eval", state, model_id, vturn_id, settings)))


def expand_key(state: str, model_id: str, pose: np.ndarray, a_load: np.ndarray) -> str:
    return digest(repr((CACHE_FORMAT, "expand", state, model_id)),
                  np.asarray(pose, np.float64), np.asarray(a_load, np.float64))
