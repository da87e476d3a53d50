"""A ten-line world in which a pile state is a dig counter per candidate.

``z[0, k]`` counts the loadings taken at candidate k (x = k m). Loaded mass
falls with digs at k and its neighbours, by coefficients drawn from a seed, so
the best order of digs matters and Eq. (Q) can be checked by hand.
"""

from __future__ import annotations

import numpy as np
from wlplan.models.heightfield import Heightfield
from wlplan.models.world_model import LoadPrediction

K = 5  # candidates


def empty_pile() -> Heightfield:
    return Heightfield(np.zeros((2, K)), (0.0, 0.0), 1.0)


def candidates(hf, region, vturn):
    return np.array([[float(k), 0.0, np.pi / 2] for k in range(K)])


class FakeModel:
    def __init__(self, seed=0, base=None, spoil=None):
        rng = np.random.default_rng(seed)
        self.base = rng.uniform(3000, 5000, K) if base is None else np.asarray(base, float)
        self.spoil = rng.uniform(0, 900, (K, K)) if spoil is None else np.asarray(spoil, float)
        self.t = rng.uniform(8, 14, K)
        self.identity = f"fake-{seed}"

    def _load(self, piles, poses):
        k = poses[:, 0].astype(int)
        counts = np.array([h.z[0] for h in piles])  # [B, K]
        mass = np.maximum(self.base[k] - (self.spoil[k] * counts).sum(1), 100.0)
        return mass, self.t[k] + 0.5 * counts[np.arange(len(k)), k], mass * 80.0

    def plan_loads(self, piles, poses, *, weights, norm):
        m, t, w = self._load(piles, poses)
        return LoadPrediction(np.tile([1.0, 0.0, 0.5, 0.5], (len(m), 1)), m, t, w)

    def predict_loads(self, piles, poses, a_load):
        m, t, w = self._load(piles, poses)
        return LoadPrediction(np.asarray(a_load, float), m, t, w)

    def expand(self, piles, poses, a_load):
        out = []
        for h, p in zip(piles, poses, strict=True):
            z = h.z.copy()
            z[0, int(p[0])] += 1.0
            out.append(h.with_z(z))
        return out


class FakeVTurn:
    """V-turn cost growing with x; V-turn-2 a little heavier with the load."""

    def __init__(self, slope=2.0):
        self.slope = slope

    def lookup(self, poses, mass):
        x = np.asarray(poses)[:, 0]
        t = 20.0 + self.slope * x
        return t, t * 2e4, t + 1e-4 * np.asarray(mass), t * 2e4 + 5.0 * np.asarray(mass)
