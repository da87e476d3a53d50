"""Φ–ψ mass balance: the soil Φ removes from the window is the soil ψ puts in the bucket.

φ and ψ are trained apart, and φ alone misses the volume a loading removes
from its window by about 6 % (docs/world-model.md) while ψ's mass is within
about 2 %. In the simulator the two agree to 0.1 % (soil leaves the window only
through the bucket). So after φ, the cut is rescaled until the window loses
exactly ψ's M / ρ: the shape of the dig comes from φ, its size from ψ. Pure
functions on arrays; the neural world model applies it in ``expand``.
"""

from __future__ import annotations

import numpy as np
from wlplan.models.errors import InputError

SCALE_BOUNDS = (0.5, 2.0)  # a larger correction means φ and ψ disagree on the dig itself


def balance_removal(before: np.ndarray, after: np.ndarray, removed: np.ndarray, *,
                    cell: float) -> np.ndarray:
    """φ's windows after [B, n, n] m, with the cut rescaled so that each removes ``removed``.

    before, after: windows [B, n, n] m before the loading and as φ predicts it;
    removed: [B] m³, the soil the bucket takes (ψ's M / ρ); cell: m.
    Only the cells φ lowers change: Δh < 0 is scaled by one factor per row,
    kept within SCALE_BOUNDS, so gains (soil pushed aside) stay φ's. A row
    with no cut, or a factor at its bound, removes what it can; heights stay
    ≥ 0. Returns float32 [B, n, n].
    """
    before = np.asarray(before, dtype=np.float64)
    after = np.asarray(after, dtype=np.float64)
    removed = np.asarray(removed, dtype=np.float64)
    if before.ndim != 3 or before.shape != after.shape:
        raise InputError(f"windows must be [B, n, n] alike, got {before.shape} and {after.shape}")
    if removed.shape != before.shape[:1]:
        raise InputError(f"removed must be [B] = [{len(before)}], got {removed.shape}")
    if not (np.isfinite(before).all() and np.isfinite(after).all()
            and np.isfinite(removed).all()):
        raise InputError("balance_removal: windows and removed volumes must be finite")
    area = cell * cell
    dz = after - before
    cut = np.minimum(dz, 0.0)
    gain = np.maximum(dz, 0.0).sum(axis=(1, 2)) * area
    cut_volume = -cut.sum(axis=(1, 2)) * area
    has_cut = cut_volume > 1e-9
    scale = np.where(has_cut, (np.maximum(removed, 0.0) + gain) / np.where(has_cut, cut_volume,
                                                                         1.0), 1.0)
    scale = np.clip(scale, *SCALE_BOUNDS)
    out = before + np.maximum(dz, 0.0) + scale[:, None, None] * cut
    return np.maximum(out, 0.0).astype(np.float32)
