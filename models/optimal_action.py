"""The optimal loading action through ψ: projected gradient descent (paper Eqs. 10–11, §4.1.1).

``a := clip(a − η ∇_a wᵀP_load(ψ(code, a)), 0, 1)`` from ``[1, 0, 0.5, 0.5]``,
at most 30 gradient evaluations, a row stopping once its cost has improved by
less than 1e-4 for 3 consecutive evaluations. The encoder code is computed once
per dig pose outside (paper Fig. 3); only ψ's MLP head runs in the loop.

Rows are independent: the cost of the batch is the sum of the rows' costs, so a
row's gradient is its own, and a finished row is frozen (taken out of the batch),
so batching many piles changes no row's result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from models.scenario import NORMALISATION, WEIGHTS, Normalisation
from models.simulator import A_LOAD_INITIAL

ETA = 0.1  # step length η of Eq. (11), a-units per unit of wᵀP gradient (docs/world-model.md)
MAX_ITER = 30  # paper §4.1.1
PATIENCE = 3  # paper §4.1.1
TOL = 1e-4  # paper §4.1.1, on the decrease of wᵀP_load per iteration


@dataclass(frozen=True)
class OptimalAction:
    """Result of the batched descent."""

    a_load: np.ndarray  # [B, 4] best action found, in [0, 1]
    mtw: np.ndarray  # [B, 3] ψ's (M kg, T s, W J) at a_load
    cost: np.ndarray  # [B] wᵀP_load at a_load
    iterations: np.ndarray  # [B] int, gradient evaluations used (≤ MAX_ITER)


def load_cost_torch(mtw: torch.Tensor, *, weights=WEIGHTS,
                    norm: Normalisation = NORMALISATION) -> torch.Tensor:
    """wᵀP_load [B] for (M kg, T s, W J) [B, 3], as :func:`models.scenario.load_cost`."""
    m = mtw[:, 0].clamp_min(norm.M_min)
    return (weights[0] * norm.M0 / m + weights[1] * mtw[:, 1] / norm.T0
            + weights[2] * mtw[:, 2] / norm.W0)


def optimal_action(
    head, code: torch.Tensor, *, weights=WEIGHTS, norm: Normalisation = NORMALISATION,
    a0=A_LOAD_INITIAL, eta: float = ETA, max_iter: int = MAX_ITER, patience: int = PATIENCE,
    tol: float = TOL,
) -> OptimalAction:
    """Eq. (10) for codes [B, C]: ``head(code, a_load [B, 4]) → (M, T, W) [B, 3]`` (ψ's MLP).

    Returns the lowest-cost action each row visited (projected descent with a fixed
    step can overshoot; the best point seen is the one to execute).
    """
    code = code.detach()
    b = code.shape[0]
    a = torch.tensor(a0, dtype=code.dtype).expand(b, 4).clone()
    best_a, best_mtw = a.clone(), torch.zeros(b, 3, dtype=code.dtype)
    best_c = torch.full((b,), float("inf"), dtype=code.dtype)
    prev_c = torch.full((b,), float("inf"), dtype=code.dtype)
    stall = torch.zeros(b, dtype=torch.long)
    iters = torch.zeros(b, dtype=torch.long)
    active = torch.arange(b)
    for _ in range(max_iter):
        if len(active) == 0:
            break
        a_req = a[active].clone().requires_grad_(True)
        mtw = head(code[active], a_req)
        c = load_cost_torch(mtw, weights=weights, norm=norm)
        (g,) = torch.autograd.grad(c.sum(), a_req)
        c, mtw = c.detach(), mtw.detach()
        better = c < best_c[active]
        rows = active[better]
        best_c[rows], best_a[rows], best_mtw[rows] = c[better], a_req.detach()[better], mtw[better]
        stall[active] = torch.where(prev_c[active] - c < tol, stall[active] + 1, 0)
        prev_c[active] = c
        iters[active] += 1
        a[active] = (a_req.detach() - eta * g).clamp(0.0, 1.0)
        active = active[stall[active] < patience]
    return OptimalAction(best_a.numpy().astype(np.float64), best_mtw.numpy().astype(np.float64),
                         best_c.numpy().astype(np.float64), iters.numpy())
