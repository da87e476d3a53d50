"""The optimal loading action through ψ: projected gradient descent (paper Eqs. 10–11, §4.1.1).

``a := clip(a − η ∇_a wᵀP_load(ψ(code, a)), 0, 1)`` from ``[1, 0, 0.5, 0.5]``,
at most 30 gradient evaluations, a row stopping once its cost has improved by
less than 1e-4 for 3 consecutive evaluations. The encoder code is computed once
per dig pose outside (paper Fig. 3); only ψ's MLP head runs in the loop.

Rows are independent: the cost of the batch is the sum of the rows' costs, so a
row's gradient is its own, and a finished row is frozen (taken out of the batch),
so batching many piles changes no row's result.

Each step's cost and gradient come from autograd through ``head`` or, for ψ's
own MLP, from :func:`psi_cost_grad`: the same operations written out, which
gives the same numbers bit for bit at about half the cost per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from wlplan.models.neural_files import ETA  # noqa: F401 - re-exported
from wlplan.models.scenario import NORMALISATION, WEIGHTS, Normalisation
from wlplan.models.simulator import A_LOAD_INITIAL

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


def autograd_cost_grad(head):
    """``(code [B, C], a [B, 4] ndarray, weights, norm) → (cost [B], mtw [B, 3], ∂cost/∂a [B, 4])``
    (NumPy) by autograd through ``head(code, a_load) → (M, T, W)``: any differentiable head."""

    def cost_grad(code, a, weights, norm):
        a_req = torch.from_numpy(a).requires_grad_(True)
        mtw = head(code, a_req)
        c = load_cost_torch(mtw, weights=weights, norm=norm)
        (g,) = torch.autograd.grad(c.sum(), a_req)
        return c.detach().numpy(), mtw.detach().numpy(), g.numpy()

    return cost_grad


def psi_cost_grad(psi):
    """``autograd_cost_grad(psi.head)``, bit for bit, with the backward pass written out.

    For ψ's MLP head (Linear, SiLU, …, Linear; see :class:`models.networks.Psi`).
    Each line of the backward pass is the formula autograd applies to the forward
    op it undoes (``derivatives.yaml``), on the same tensors in the same order, so
    the rounding is the same; what goes is the graph bookkeeping, about half of a
    step's time at 64 rows (docs/world-model.md). A test checks the equality.
    """
    mods = list(psi.mlp)
    linears = mods[0::2]
    if not (all(isinstance(m, nn.Linear) for m in linears)
            and all(isinstance(m, nn.SiLU) for m in mods[1::2]) and len(mods) % 2 == 1):
        raise TypeError("psi_cost_grad needs ψ's head as Linear, SiLU, …, Linear")
    silu_backward = torch.ops.aten.silu_backward

    def cost_grad(code, a, weights, norm):
        with torch.no_grad():
            x = torch.cat([code, 2.0 * torch.from_numpy(a).to(code.dtype) - 1.0], 1)
            pre = []
            for lin in linears[:-1]:
                pre.append(F.linear(x, lin.weight, lin.bias))
                x = F.silu(pre[-1])
            mtw = psi.y_mean + psi.y_std * F.linear(x, linears[-1].weight, linears[-1].bias)
            c = load_cost_torch(mtw, weights=weights, norm=norm)
            # d c / d mtw, column by column as load_cost_torch built it: w0 M0 · (1/m)
            # (reciprocal, then mul), w1 · T / T0 (mul, then div), likewise W.
            ones = torch.ones_like(c)
            m = mtw[:, 0]
            r = m.clamp_min(norm.M_min).reciprocal()
            g_m = -(ones * (weights[0] * norm.M0)) * (r * r)
            g_m = torch.where(m >= norm.M_min, g_m, torch.scalar_tensor(0.0, dtype=g_m.dtype))
            g_t = (ones / norm.T0) * weights[1]
            g_w = (ones / norm.W0) * weights[2]
            g = torch.stack([g_m, g_t, g_w], 1) * psi.y_std
            g = g.mm(linears[-1].weight)
            for lin, z in zip(linears[-2::-1], pre[::-1], strict=True):
                g = silu_backward(g, z).mm(lin.weight)
            g = g[:, code.shape[1]:] * 2.0
        return c.numpy(), mtw.numpy(), g.numpy()

    return cost_grad


def psi_split_cost_grad(psi):
    """:func:`psi_cost_grad` with what does not change between steps computed once.

    Returns ``(prepare, cost_grad)``. ``prepare(code [B, C]) → u [B, H]`` is ψ's first
    layer without the action's share: ``W[:, :C] code + b − W[:, C:] 1`` (the action
    enters as ``2a − 1``). A row's code is the same at every step of the descent, so
    a step multiplies only the action's 4 columns (``u + 2 W[:, C:] a``), and the
    backward pass stops at them. The output scale (``y_std``, ``y_mean``) is folded
    into the last layer, and the objective's gradient in T and W is a constant row:
    about half the operations of :func:`psi_cost_grad`'s step. Pass ``u`` to
    :func:`optimal_action` in place of the codes. Equal to :func:`psi_cost_grad` to
    float32 rounding (sums are split and regrouped), not bit for bit; a test bounds
    the difference.
    """
    mods = list(psi.mlp)
    linears = mods[0::2]
    if not (all(isinstance(m, nn.Linear) for m in linears) and len(mods) >= 3
            and all(isinstance(m, nn.SiLU) for m in mods[1::2]) and len(mods) % 2 == 1):
        raise TypeError("psi_split_cost_grad needs ψ's head as Linear, SiLU, …, Linear")
    silu_backward = torch.ops.aten.silu_backward
    with torch.inference_mode():
        first, last = linears[0], linears[-1]
        c = first.in_features - 4
        w_code_t = first.weight[:, :c].t()  # [C, H]
        w_a = first.weight[:, c:]  # [H, 4]
        b0 = first.bias - w_a.sum(1)  # [H]
        w_a2, w_a2_t = 2.0 * w_a, (2.0 * w_a).t().contiguous()
        rest = [(lin.weight, lin.weight.t(), lin.bias) for lin in linears[1:-1]]
        v = last.weight * psi.y_std[:, None]  # [3, H]: ∂(M, T, W)/∂ last hidden layer
        v_t, b_last = v.t().contiguous(), last.bias * psi.y_std + psi.y_mean

    def prepare(code: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return torch.addmm(b0, code, w_code_t)

    def cost_grad(u, a, weights, norm):
        k0, k1, k2 = weights[0] * norm.M0, weights[1] / norm.T0, weights[2] / norm.W0
        with torch.inference_mode():
            pre = [torch.addmm(u, torch.from_numpy(a).to(u.dtype), w_a2_t)]
            x = F.silu(pre[0])
            for _, w_t, b in rest:
                pre.append(torch.addmm(b, x, w_t))
                x = F.silu(pre[-1])
            mtw = torch.addmm(b_last, x, v_t).numpy()  # [B, 3] M kg, T s, W J
            m = mtw[:, 0]
            mc = np.maximum(m, mtw.dtype.type(norm.M_min))
            cost = k0 / mc + k1 * mtw[:, 1] + k2 * mtw[:, 2]
            g_m = np.where(m >= norm.M_min, -k0 / (mc * mc), 0.0).astype(mtw.dtype)
            g = torch.addmm(k1 * v[1] + k2 * v[2], torch.from_numpy(g_m)[:, None], v[:1])
            for (w, _, _), z in zip(rest[::-1], pre[:0:-1], strict=True):
                g = silu_backward(g, z).mm(w)
            g = silu_backward(g, pre[0]).mm(w_a2)
        return cost.astype(mtw.dtype), mtw, g.numpy()

    return prepare, cost_grad


def optimal_action(
    head, code: torch.Tensor, *, weights=WEIGHTS, norm: Normalisation = NORMALISATION,
    a0=A_LOAD_INITIAL, eta: float = ETA, max_iter: int = MAX_ITER, patience: int = PATIENCE,
    tol: float = TOL, cost_grad=None,
) -> OptimalAction:
    """Eq. (10) for codes [B, C]: ``head(code, a_load [B, 4]) → (M, T, W) [B, 3]`` (ψ's MLP).

    ``cost_grad`` (default ``autograd_cost_grad(head)``) gives each step's cost and
    gradient; :func:`psi_cost_grad` is the fast one for ψ. Returns the lowest-cost
    action each row visited (projected descent with a fixed step can overshoot;
    the best point seen is the one to execute).
    """
    if cost_grad is None:
        cost_grad = autograd_cost_grad(head)
    code = code.detach()
    b = code.shape[0]
    dt = np.float32 if code.dtype == torch.float32 else np.float64
    best_a = np.tile(np.asarray(a0, dtype=dt), (b, 1))
    best_mtw = np.zeros((b, 3), dt)
    best_c = np.full(b, np.inf, dt)
    iters = np.zeros(b, np.int64)
    # The active rows' state is kept compact (row i of these is original row idx[i]) and
    # in NumPy, where ~20 small ops per iteration cost less than as torch ops (3–5 % of
    # the whole descent in an interleaved A/B at 64 and 256 rows). ψ sees exactly the
    # rows and values it saw with torch bookkeeping, so the results are bit for bit the same.
    idx = np.arange(b)
    a = best_a.copy()
    prev_c = np.full(b, np.inf, dt)
    stall = np.zeros(b, np.int64)
    code_act = code
    for _ in range(max_iter):
        if len(idx) == 0:
            break
        c, mtw, g = cost_grad(code_act, a, weights, norm)
        better = c < best_c[idx]
        rows = idx[better]
        best_c[rows], best_a[rows], best_mtw[rows] = c[better], a[better], mtw[better]
        stall = np.where(prev_c - c < tol, stall + 1, 0)
        prev_c = c
        iters[idx] += 1
        a = np.clip(a - eta * g, 0.0, 1.0)
        keep = stall < patience
        if not keep.all():
            idx, a, prev_c, stall = idx[keep], a[keep], prev_c[keep], stall[keep]
            code_act = code_act[torch.from_numpy(keep)]
    return OptimalAction(best_a.astype(np.float64), best_mtw.astype(np.float64),
                         best_c.astype(np.float64), iters)
