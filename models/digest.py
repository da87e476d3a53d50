"""Content digests: one SHA-256 recipe for every key that names what an answer depends on.

A digest feeds its parts to SHA-256 in order: text as UTF-8, arrays as their C-order
bytes. A *spec* (a JSON-ready dict: a search's settings, a V-turn table's parameters)
is first written as canonical JSON (sorted keys, strict numbers), so equal specs give
equal digests whatever order their keys were built in.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np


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
