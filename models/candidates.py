"""The evaluation of every dig candidate at one pile state, and what it depends on.

:class:`Settings` is what an evaluation depends on besides the pile (the objective's
weights and normalisation, the dig region, the nominal strategy's fixed action);
:class:`Candidates` is the evaluation: per ``listup`` candidate its loading action,
predicted M, T, W and V-turn costs, the paper's performance vector and one-step costs
over them. Candidates travel from a worker and rest in the state cache as rows of
:data:`ROW` float64 numbers (:meth:`Candidates.to_rows`, :meth:`Candidates.from_rows`):
pose (x m, y m, θ rad), a_load (4), load M kg, T s, W J, V-turn t1 s, w1 J, t2 s, w2 J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from wlplan.models.scenario import (
    DIG_REGION,
    DUMP_TIME,
    NORMALISATION,
    WEIGHTS,
    Normalisation,
    Region,
    performance,
)

ROW = 14  # floats per candidate row: pose 3, a_load 4, load 3, V-turns 4


@dataclass(frozen=True)
class Settings:
    """What an evaluation depends on besides the pile (part of every cache key)."""

    weights: tuple[float, float, float] = WEIGHTS  # w on P = [M0/M, T/T0, W/W0]
    norm: Normalisation = NORMALISATION
    region: Region = DIG_REGION
    fixed_action: tuple[float, float, float, float] | None = None  # nominal: no optimisation


@dataclass(frozen=True)
class Candidates:
    """Evaluation of every dig candidate at one pile state (one "prediction" per row)."""

    poses: np.ndarray  # [I, 3] (x m, y m, θ rad), listup order
    a_load: np.ndarray  # [I, 4]
    load: np.ndarray  # [I, 3] predicted loading M kg, T s, W J
    vturn: np.ndarray  # [I, 4] V-turn-1 time s, work J, V-turn-2 time s, work J

    def __len__(self) -> int:
        return len(self.poses)

    def to_rows(self) -> np.ndarray:
        """[I, ROW] float64: pose, a_load, load, V-turns side by side."""
        return np.concatenate([self.poses, self.a_load, self.load, self.vturn],
                              axis=1).astype(np.float64)

    @classmethod
    def from_rows(cls, rows: np.ndarray) -> Candidates:
        """Inverse of :meth:`to_rows`, bit for bit."""
        a = np.asarray(rows, np.float64).reshape(-1, ROW)
        return cls(a[:, 0:3].copy(), a[:, 3:7].copy(), a[:, 7:10].copy(), a[:, 10:14].copy())

    def performance(self, norm: Normalisation) -> dict[str, np.ndarray]:
        """P per subtask, each [I, 3] (paper Eq. 1): load, V-turn-1, V-turn-2, dump."""
        return performance(self.load, self.vturn, norm)

    def cost(self, strategy: str, settings: Settings) -> np.ndarray:
        """One-step evaluation function per candidate, [I] (paper §4.4.1–4.4.3)."""
        w = np.asarray(settings.weights)
        if strategy == "max-loading":
            return self.performance(settings.norm)["load"] @ w  # Q_loading
        if strategy == "nominal":
            p = self.performance(settings.norm)
            return (p["vturn1"] + p["vturn2"]) @ w  # Q_nominal
        return greedy_cost(self.load, self.vturn, settings)  # Q_greedy = wᵀP


def greedy_cost(load: np.ndarray, vturn: np.ndarray, settings: Settings) -> np.ndarray:
    """Q_greedy = wᵀP [I] of candidates' load [I, 3] and V-turn costs [I, 4]: a row's
    cost is the same to the last bit in any batch (a test pins it), so the search
    scores a whole frontier's candidates at once."""
    return _summed_performance(load, vturn, settings.norm) @ np.asarray(settings.weights)


def _summed_performance(load: np.ndarray, vturn: np.ndarray, norm) -> np.ndarray:
    """``sum(performance(load, vturn, norm).values())`` [I, 3], bit for bit (the search's
    tie-breaks depend on the last bits): the same divisions, added in the same order —
    load, V-turn 1, V-turn 2, dump —, without the four [I, 3] stacks. The search scores
    every state it is answered this way, in the coordinator (a test pins the equality)."""
    p = np.empty((len(load), 3))
    # the other subtasks' mass terms and the dump's work are zeros: adding them is exact
    p[:, 0] = norm.M0 / np.maximum(load[:, 0], norm.M_min)
    p[:, 1] = load[:, 1] / norm.T0 + vturn[:, 0] / norm.T0 + vturn[:, 2] / norm.T0 + (
        DUMP_TIME / norm.T0)
    p[:, 2] = load[:, 2] / norm.W0 + vturn[:, 1] / norm.W0 + vturn[:, 3] / norm.W0
    return p
