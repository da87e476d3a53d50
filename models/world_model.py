"""The world-model interface the search calls (paper §4.1, Eqs. 5–6), and the oracle.

Any model with these three batched methods plugs into the search (the paper:
"the method should apply to any kind of world model"). The search never knows
whether it holds the neural networks (``models.neural``) or the reference
simulator itself (:class:`OracleWorldModel`, which executes instead of
predicting).
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield
from wlplan.models.scenario import NORMALISATION, WEIGHTS, Normalisation, load_cost
from wlplan.models.simulator import (
    A_LOAD_INITIAL,
    DEFAULT_PARAMS,
    SIM_VERSION,
    SimParams,
    check_action,
    simulate,
)


@dataclass(frozen=True)
class LoadPrediction:
    """Loading outcomes for a batch of (pile, pose) pairs."""

    a_load: np.ndarray  # [B, 4] controller parameters in [0, 1]
    mass: np.ndarray  # [B] kg
    time: np.ndarray  # [B] s
    work: np.ndarray  # [B] J

    def cost(self, *, weights=WEIGHTS, norm: Normalisation = NORMALISATION) -> np.ndarray:
        """wᵀP_load per row, [B] (paper Eq. 10)."""
        return np.asarray(load_cost(self.mass, self.time, self.work, weights=weights, norm=norm))


@runtime_checkable
class WorldModel(Protocol):
    """Batched world model: Φ (``expand``) and ψ with its optimal action (``plan_loads``)."""

    @property
    def identity(self) -> str:
        """A content identity (weights or parameters hash): equal identity, equal answers."""
        ...

    def plan_loads(
        self, piles: Sequence[Heightfield], poses: np.ndarray, *, weights=WEIGHTS,
        norm: Normalisation = NORMALISATION,
    ) -> LoadPrediction:
        """Optimal a_load (Eq. 10) and the predicted M, T, W for each (pile, pose [B, 3])."""
        ...

    def predict_loads(
        self, piles: Sequence[Heightfield], poses: np.ndarray, a_load: np.ndarray
    ) -> LoadPrediction:
        """Predicted M, T, W for given actions a_load [B, 4] (ψ, Eq. 6)."""
        ...

    def expand(
        self, piles: Sequence[Heightfield], poses: np.ndarray, a_load: np.ndarray
    ) -> list[Heightfield]:
        """The pile after each loading (Φ, Eq. 5)."""
        ...


def check_batch(piles, poses, a_load=None) -> tuple[list, np.ndarray, np.ndarray | None]:
    """Validate a batch: B piles, poses [B, 3], optional actions [B, 4]."""
    piles = list(piles)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise InputError(f"poses must be [B, 3] (x, y, theta), got shape {poses.shape}")
    if len(piles) != len(poses):
        raise InputError(f"{len(piles)} piles for {len(poses)} poses")
    if not all(isinstance(h, Heightfield) for h in piles):
        raise InputError("piles must be Heightfield objects")
    if a_load is not None:
        a_load = np.asarray(a_load, dtype=np.float64)
        if a_load.shape != (len(poses), 4):
            raise InputError(f"a_load must be [B, 4] = [{len(poses)}, 4], got {a_load.shape}")
        for a in a_load:
            check_action(a)
    return piles, poses, a_load


# The oracle's derivative-free optimal action: the initial guess plus a coarse grid over
# the two thresholds and spans. 25 simulations per (pile, pose): exact in the simulator,
# unlike gradients, which the piecewise simulator does not have.
_ORACLE_ACTIONS = np.array(
    [A_LOAD_INITIAL]
    + [list(a) for a in itertools.product((0.4, 1.0), (0.0, 0.5), (0.0, 0.5, 1.0), (0.0, 0.5))],
    dtype=np.float64,
)


class OracleWorldModel:
    """The reference simulator behind the world-model interface (it executes, not predicts)."""

    def __init__(self, params: SimParams = DEFAULT_PARAMS, actions: np.ndarray | None = None):
        self.params = params
        self.actions = _ORACLE_ACTIONS if actions is None else np.asarray(actions, np.float64)
        self._identity = "oracle-" + hashlib.sha256(
            repr((SIM_VERSION, params, self.actions.tobytes())).encode()
        ).hexdigest()[:16]

    @property
    def identity(self) -> str:
        return self._identity

    def plan_loads(self, piles, poses, *, weights=WEIGHTS, norm=NORMALISATION) -> LoadPrediction:
        piles, poses, _ = check_batch(piles, poses)
        best_a, out = [], []
        for hf, pose in zip(piles, poses, strict=True):
            rs = [simulate(hf, pose, a, params=self.params) for a in self.actions]
            costs = [float(load_cost(r.mass, r.time, r.work, weights=weights, norm=norm))
                     for r in rs]
            i = int(np.argmin(costs))  # first minimum: ties go to the earlier action
            best_a.append(self.actions[i])
            out.append((rs[i].mass, rs[i].time, rs[i].work))
        return _prediction(np.array(best_a).reshape(-1, 4), out)

    def predict_loads(self, piles, poses, a_load) -> LoadPrediction:
        piles, poses, a_load = check_batch(piles, poses, a_load)
        rs = [simulate(h, p, a, params=self.params)
              for h, p, a in zip(piles, poses, a_load, strict=True)]
        return _prediction(a_load, [(r.mass, r.time, r.work) for r in rs])

    def expand(self, piles, poses, a_load) -> list[Heightfield]:
        piles, poses, a_load = check_batch(piles, poses, a_load)
        return [simulate(h, p, a, params=self.params).heightfield
                for h, p, a in zip(piles, poses, a_load, strict=True)]


def _prediction(a_load: np.ndarray, mtw) -> LoadPrediction:
    mtw = np.asarray(mtw, dtype=np.float64).reshape(-1, 3)
    return LoadPrediction(np.asarray(a_load, np.float64).reshape(-1, 4),
                          mtw[:, 0], mtw[:, 1], mtw[:, 2])
