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

The world model runs the whole descent of ψ's MLP as one compiled loop
(:func:`psi_compiled_descent`): the same steps, stopping rule and best-point rule
with no per-step framework calls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from wlplan.models.jit import jit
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


def psi_compiled_descent(psi):
    """:func:`optimal_action` for ψ's MLP head as one compiled loop, or None without Numba.

    Returns ``solve(u, *, weights, norm, eta, a0, max_iter, patience, tol) →
    OptimalAction`` for ``u`` [B, H] = ``prepare(code)`` of :func:`psi_split_cost_grad`
    (the code's share of ψ's first layer). Each step is the split step's forward and
    backward pass, and the loop keeps :func:`optimal_action`'s rules: the same start,
    step, clip, stall count and lowest-cost point. It is float32 throughout, with the
    sigmoid's exponential a polynomial (within 1.2e-7 of torch's sigmoid): equal to the
    torch descent to float32 rounding, not bit for bit; a test bounds the difference.
    A row's numbers do not depend on the rows beside it (no fast-math reordering), so
    a batch gives each row what it would get alone. Raises TypeError for a head that is
    not Linear, SiLU, …, Linear with at least one hidden layer.
    """
    mods = list(psi.mlp)
    linears = mods[0::2]
    if not (all(isinstance(m, nn.Linear) for m in linears) and len(mods) >= 3
            and all(isinstance(m, nn.SiLU) for m in mods[1::2]) and len(mods) % 2 == 1):
        raise TypeError("psi_compiled_descent needs ψ's head as Linear, SiLU, …, Linear")
    if not hasattr(_descent_kernel, "py_func"):  # pragma: no cover - numba is a dependency
        return None
    f32 = np.float32
    with torch.inference_mode():
        first, last = linears[0], linears[-1]
        w_a2_t = (2.0 * first.weight[:, first.in_features - 4:]).t().contiguous().numpy()  # [4, H]
        hidden = linears[1:-1]
        h = first.out_features
        w_h_t = np.stack([lin.weight.t().numpy() for lin in hidden]).astype(f32) if hidden \
            else np.zeros((0, h, h), f32)  # [L, H, H]: hidden layer l's W transposed
        b_h = np.stack([lin.bias.numpy() for lin in hidden]).astype(f32) if hidden \
            else np.zeros((0, h), f32)
        v = (last.weight * psi.y_std[:, None]).numpy()  # [3, H]: ∂(M, T, W)/∂ last layer
        v_t = np.ascontiguousarray(v.T)
        b_last = (last.bias * psi.y_std + psi.y_mean).numpy()

    def solve(u: torch.Tensor, *, weights=WEIGHTS, norm: Normalisation = NORMALISATION,
              eta: float = ETA, a0=A_LOAD_INITIAL, max_iter: int = MAX_ITER,
              patience: int = PATIENCE, tol: float = TOL) -> OptimalAction:
        k0, k1, k2 = weights[0] * norm.M0, weights[1] / norm.T0, weights[2] / norm.W0
        g_tw = (f32(k1) * v[1] + f32(k2) * v[2]).astype(f32)  # ∂cost/∂ last layer via T, W
        u_t = np.ascontiguousarray(u.detach().numpy().T, dtype=f32)  # [H, B]
        b = u_t.shape[1]
        best_a, best_mtw = np.empty((b, 4), f32), np.empty((b, 3), f32)
        best_c, iters = np.empty(b, f32), np.empty(b, np.int64)
        _descent_kernel(u_t, w_a2_t, w_h_t, b_h, v_t, b_last, g_tw, f32(k0), f32(k1), f32(k2),
                        f32(norm.M_min), np.asarray(a0, f32), f32(eta), int(max_iter),
                        int(patience), f32(tol), best_a, best_mtw, best_c, iters)
        return OptimalAction(best_a.astype(np.float64), best_mtw.astype(np.float64),
                             best_c.astype(np.float64), iters)

    return solve


@jit
def _sigmoid(z, out, t, k):  # pragma: no cover - compiled
    """out = 1 / (1 + exp(-z)) for z, out [h, b] float32; t [b] float32, k [b] int32 scratch.

    exp is Cephes' expf: 2^f · p(r), r = x − f ln 2 (ln 2 in two parts), p of degree 7,
    the power of two written as its exponent bits; plain arithmetic, so the loop is
    vectorised where libm's expf would be a call per element.
    """
    e = k.view(np.float32)
    for j in range(z.shape[0]):
        for i in range(z.shape[1]):
            x = min(max(-z[j, i], np.float32(-87.0)), np.float32(88.0))
            f = np.floor(x * np.float32(1.44269504088896341) + np.float32(0.5))
            r = x - f * np.float32(0.693359375) + f * np.float32(2.12194440e-4)
            p = np.float32(1.9875691500e-4)
            p = p * r + np.float32(1.3981999507e-3)
            p = p * r + np.float32(8.3334519073e-3)
            p = p * r + np.float32(4.1665795894e-2)
            p = p * r + np.float32(1.6666665459e-1)
            p = p * r + np.float32(5.0000001201e-1)
            t[i] = p * (r * r) + r + np.float32(1.0)
            k[i] = (np.int32(f) + np.int32(127)) << np.int32(23)
        for i in range(z.shape[1]):
            out[j, i] = np.float32(1.0) / (np.float32(1.0) + t[i] * e[i])


@jit
def _descent_kernel(u, w_a2_t, w_h_t, b_h, v_t, b_last, g_tw, k0, k1, k2, m_min, a0, eta,
                    max_iter, patience, tol, best_a, best_mtw, best_c, iters):  # pragma: no cover
    """The descent of :func:`psi_compiled_descent` in place on best_a [B, 4], best_mtw
    [B, 3], best_c [B], iters [B]. Arrays are [unit, row]: every inner loop runs over
    the rows, which are independent, so it vectorises without reordering a row's sums.
    A finished row is carried along (its numbers no longer read) rather than compacted.
    """
    h, b = u.shape
    n_hidden = w_h_t.shape[0]
    zero, one = np.float32(0.0), np.float32(1.0)
    pre = np.empty((n_hidden + 1, h, b), np.float32)  # each layer's pre-activation
    sig = np.empty((n_hidden + 1, h, b), np.float32)  # and its sigmoid
    x = np.empty((h, b), np.float32)
    y = np.empty((h, b), np.float32)
    t_scr, k_scr = np.empty(b, np.float32), np.empty(b, np.int32)
    a = np.empty((4, b), np.float32)
    m, t, w, g_m = (np.empty(b, np.float32), np.empty(b, np.float32),
                    np.empty(b, np.float32), np.empty(b, np.float32))
    prev = np.empty(b, np.float32)
    prev[:] = np.inf
    stall = np.zeros(b, np.int64)
    active = np.ones(b, np.bool_)
    for r in range(b):
        for c in range(4):
            a[c, r] = a0[c]
            best_a[r, c] = a0[c]
        for c in range(3):
            best_mtw[r, c] = zero
        best_c[r] = np.inf
        iters[r] = 0
    n_active = b
    for _ in range(max_iter):
        if n_active == 0:
            break
        # forward: u + 2 W_a a, then SiLU and the hidden layers
        for j in range(h):
            for r in range(b):
                pre[0, j, r] = (u[j, r] + a[0, r] * w_a2_t[0, j] + a[1, r] * w_a2_t[1, j]
                                + a[2, r] * w_a2_t[2, j] + a[3, r] * w_a2_t[3, j])
        for layer in range(n_hidden + 1):
            if layer > 0:
                for j in range(h):
                    bj = b_h[layer - 1, j]
                    for r in range(b):
                        pre[layer, j, r] = bj
                    for i in range(h):
                        wij = w_h_t[layer - 1, i, j]
                        for r in range(b):
                            pre[layer, j, r] += x[i, r] * wij
            _sigmoid(pre[layer], sig[layer], t_scr, k_scr)
            for j in range(h):
                for r in range(b):
                    x[j, r] = pre[layer, j, r] * sig[layer, j, r]
        for r in range(b):
            m[r], t[r], w[r] = b_last[0], b_last[1], b_last[2]
        for i in range(h):
            v0, v1, v2 = v_t[i, 0], v_t[i, 1], v_t[i, 2]
            for r in range(b):
                m[r] += x[i, r] * v0
                t[r] += x[i, r] * v1
                w[r] += x[i, r] * v2
        # the step's cost, the best point, the stall count (optimal_action's rules)
        for r in range(b):
            if not active[r]:
                continue
            mc = max(m[r], m_min)
            c = k0 / mc + k1 * t[r] + k2 * w[r]
            if c < best_c[r]:
                best_c[r] = c
                for q in range(4):
                    best_a[r, q] = a[q, r]
                best_mtw[r, 0], best_mtw[r, 1], best_mtw[r, 2] = m[r], t[r], w[r]
            stall[r] = stall[r] + 1 if prev[r] - c < tol else 0
            prev[r] = c
            iters[r] += 1
            g_m[r] = -k0 / (mc * mc) if m[r] >= m_min else zero
        # backward: y is the gradient at the current layer's output
        for j in range(h):
            gt, v0 = g_tw[j], v_t[j, 0]
            for r in range(b):
                y[j, r] = gt + g_m[r] * v0
        for layer in range(n_hidden, -1, -1):
            for j in range(h):  # through SiLU: s (1 + z (1 - s))
                for r in range(b):
                    s = sig[layer, j, r]
                    y[j, r] = y[j, r] * s * (one + pre[layer, j, r] * (one - s))
            if layer == 0:
                break
            for i in range(h):
                for r in range(b):
                    x[i, r] = zero
            for j in range(h):
                for i in range(h):
                    wij = w_h_t[layer - 1, i, j]
                    for r in range(b):
                        x[i, r] += y[j, r] * wij
            x, y = y, x  # the gradient at the layer below; the other buffer is scratch
        for q in range(4):  # the action's gradient, the projected step
            for r in range(b):
                x[0, r] = zero
            for j in range(h):
                wqj = w_a2_t[q, j]
                for r in range(b):
                    x[0, r] += y[j, r] * wqj
            for r in range(b):
                if active[r]:
                    a[q, r] = min(max(a[q, r] - eta * x[0, r], zero), one)
        for r in range(b):
            if active[r] and stall[r] >= patience:
                active[r] = False
                n_active -= 1
