"""Cache keys: SHA-256 digests of what an answer depends on (``models.digest``, where the
pile state's content hash and the entries' checksums, both XXH3-128, are made too).

An evaluation's key covers the pile state, the world model's identity, the V-turn
table's hash and the evaluation settings; an expansion's, the state, the pose, the
action and the model. So shared subtrees, a chosen child's rollout reused next cycle,
transposed action orders and whole depth sweeps all land on the same entries.
"""

from __future__ import annotations

import functools

import numpy as np
from wlplan.models.candidates import Settings
from wlplan.models.digest import (  # noqa: F401 - the state recipe, exported from here too
    checksum,
    digest,
    finish_checksum,
    state_checksum,
    state_digests,
    state_hash,
)

CACHE_FORMAT = "wlplan-cache-3"  # part of every key, and the store's format attribute


def eval_key(state: str, model_id: str, vturn_id: str, settings: Settings) -> str:
    # repr((CACHE_FORMAT, "eval", state, model_id, vturn_id, settings)), with the settings'
    # repr made once per distinct settings (a dataclass repr is ~10 µs, and the coordinator
    # keys every state every search asks for)
    return digest(f"({CACHE_FORMAT!r}, 'eval', {state!r}, {model_id!r}, {vturn_id!r}, "
                  f"{_settings_repr(settings)})")


@functools.lru_cache(maxsize=256)
def _settings_repr(settings: Settings) -> str:
    return repr(settings)


def expand_key(state: str, model_id: str, pose: np.ndarray, a_load: np.ndarray) -> str:
    return digest(repr((CACHE_FORMAT, "expand", state, model_id)),
                  np.asarray(pose, np.float64), np.asarray(a_load, np.float64))
