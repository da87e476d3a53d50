import dataclasses

import numpy as np
import pytest
import torch
from wlplan.models.networks import Psi
from wlplan.models.optimal_action import MAX_ITER, load_cost_torch, optimal_action
from wlplan.models.scenario import NORMALISATION as NORM
from wlplan.models.scenario import load_cost


@pytest.fixture(scope="module")
def psi():
    torch.manual_seed(3)
    return Psi().eval()


def test_cost_matches_the_numpy_cost():
    mtw = torch.tensor([[4000.0, 10.0, 4e5], [10.0, 5.0, 1e5]], dtype=torch.float64)
    want = load_cost(mtw[:, 0].numpy(), mtw[:, 1].numpy(), mtw[:, 2].numpy())
    assert np.allclose(load_cost_torch(mtw).numpy(), want)


def _code_target_head(code, a):
    """A fake head with each row's optimum at its code: rows converge at different speeds."""
    d = ((a - code) ** 2).sum(1)
    return torch.stack([torch.full_like(d, 4000.0), 10 + d * 46.27, torch.full_like(d, 4e5)], 1)


@pytest.mark.parametrize("which", ["psi", "fake"])
def test_batched_equals_row_by_row(psi, which):
    torch.manual_seed(1)
    if which == "psi":
        head = psi.head
        with torch.no_grad():
            code = psi.encode(torch.rand(12, 36, 36) * 1.5)
    else:
        head, code = _code_target_head, torch.rand(12, 4) * 1.4 - 0.2
    batch = optimal_action(head, code)
    if which == "fake":
        assert len(set(batch.iterations.tolist())) > 1  # rows stop on their own criterion
    for i in range(len(code)):
        one = optimal_action(head, code[i:i + 1])
        assert np.allclose(one.a_load, batch.a_load[i], atol=1e-5)
        assert one.iterations[0] == batch.iterations[i]


def _quadratic(target):
    """A fake head whose cost is minimal at ``target`` (projected onto the box)."""
    t = torch.tensor(target, dtype=torch.float32)

    def head(code, a):
        d = ((a - t) ** 2).sum(1)
        return torch.stack([torch.full_like(d, 1e6), d * 46.27, torch.zeros_like(d)], 1)

    return head


def test_descends_to_the_box_projected_minimum():
    code = torch.zeros(2, 1)
    res = optimal_action(_quadratic([0.3, 1.4, 0.5, -0.2]), code, eta=0.4)
    assert np.allclose(res.a_load, [[0.3, 1.0, 0.5, 0.0]] * 2, atol=1e-2)
    assert ((res.a_load >= 0) & (res.a_load <= 1)).all()
    assert (res.iterations <= MAX_ITER).all()


def test_start_is_kept_when_it_is_optimal():
    res = optimal_action(_quadratic([1.0, 0.0, 0.5, 0.5]), torch.zeros(1, 1))
    assert np.allclose(res.a_load, [[1.0, 0.0, 0.5, 0.5]])
    assert res.iterations[0] == 4  # patience 3 after the first evaluation


def test_never_worse_than_the_start(psi):
    with torch.no_grad():
        code = psi.encode(torch.rand(16, 36, 36))
        start = load_cost_torch(psi.head(code, torch.tensor([[1.0, 0.0, 0.5, 0.5]] * 16)))
    res = optimal_action(psi.head, code)
    assert (res.cost <= start.numpy() + 1e-6).all()


@pytest.mark.parametrize("weights", [(2.0, 1.0, 1.0), (2.0, 1.0, 4.0), (2.0, 4.0, 1.0)])
def test_written_out_gradient_is_autograd_bit_for_bit(weights):
    from wlplan.models.neural import NeuralWorldModel
    from wlplan.models.optimal_action import autograd_cost_grad, psi_cost_grad

    psi = NeuralWorldModel.load().psi
    rng = np.random.default_rng(7)
    # M_min raised so that some rows sit on the clamp (zero mass gradient) and some not.
    norm = dataclasses.replace(NORM, M_min=3000.0)
    clamped = rows = 0
    for b in (1, 5, 64, 200):
        h = rng.uniform(0.0, 3.0, (b, 36, 36)).astype(np.float32) * rng.uniform(0.0, 1.5, (b, 1, 1))
        with torch.no_grad():
            code = psi.encode(torch.from_numpy(h.astype(np.float32)))
        a = rng.uniform(-0.2, 1.2, (b, 4)).clip(0.0, 1.0).astype(np.float32)
        for nm in (NORM, norm):
            want = autograd_cost_grad(psi.head)(code, a, weights, nm)
            got = psi_cost_grad(psi)(code, a, weights, nm)
            for w, g in zip(want, got, strict=True):
                assert w.dtype == g.dtype and np.array_equal(w, g)
            clamped += int((got[1][:, 0] < nm.M_min).sum())
            rows += b
    assert 0 < clamped < rows  # rows on the clamp and rows off it were both compared
    res_auto = optimal_action(psi.head, code, weights=weights)
    res_fast = optimal_action(psi.head, code, weights=weights, cost_grad=psi_cost_grad(psi))
    assert np.array_equal(res_auto.a_load, res_fast.a_load)
    assert np.array_equal(res_auto.iterations, res_fast.iterations)


def test_written_out_gradient_refuses_another_head():
    from wlplan.models.optimal_action import psi_cost_grad

    psi = Psi()
    psi.mlp = torch.nn.Sequential(torch.nn.Linear(68, 3), torch.nn.Tanh(), torch.nn.Linear(3, 3))
    with pytest.raises(TypeError, match="Linear, SiLU"):
        psi_cost_grad(psi)


@pytest.mark.parametrize("weights", [(2.0, 1.0, 1.0), (2.0, 1.0, 4.0)])
def test_split_first_layer_is_the_written_out_gradient_to_rounding(weights):
    """psi_split_cost_grad (the code's share of ψ's first layer computed once) gives
    psi_cost_grad's cost, (M, T, W) and gradient to float32 rounding, on and off the
    mass clamp, and the descent on it the same costs."""
    from wlplan.models.neural import NeuralWorldModel
    from wlplan.models.optimal_action import psi_cost_grad, psi_split_cost_grad

    psi = NeuralWorldModel.load().psi
    prepare, split = psi_split_cost_grad(psi)
    rng = np.random.default_rng(3)
    norm = dataclasses.replace(NORM, M_min=3000.0)
    for b in (1, 64, 200):
        h = rng.uniform(0.0, 3.0, (b, 36, 36)).astype(np.float32) * rng.uniform(0.0, 1.5, (b, 1, 1))
        with torch.no_grad():
            code = psi.encode(torch.from_numpy(h.astype(np.float32)))
        a = rng.uniform(-0.2, 1.2, (b, 4)).clip(0.0, 1.0).astype(np.float32)
        for nm in (NORM, norm):
            want = psi_cost_grad(psi)(code, a, weights, nm)
            got = split(prepare(code), a, weights, nm)
            for w, g in zip(want, got, strict=True):
                assert w.dtype == g.dtype
                np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5 * np.abs(w).max())
    want = optimal_action(psi.head, code, weights=weights, cost_grad=psi_cost_grad(psi))
    got = optimal_action(psi.head, prepare(code), weights=weights, cost_grad=split)
    # 30 projected steps can carry a last-bit difference into an action where the cost is
    # flat (the same happens between batch sizes of the unsplit descent); the cost reached
    # is what must agree, to the tolerance each step's gradient is held to above
    np.testing.assert_allclose(got.cost, want.cost, rtol=1e-4)
    assert (np.abs(got.a_load - want.a_load) <= 1e-5).mean() >= 0.99


def test_model_with_a_head_the_split_cannot_take_falls_back_to_autograd():
    """A ψ head without a hidden layer (one Linear) is not the split's Linear, SiLU, …,
    Linear: the model's descent is then autograd's, and plans as optimal_action does."""
    from wlplan.models.listup import listup
    from wlplan.models.networks import Phi, PsiConfig
    from wlplan.models.neural import NeuralWorldModel
    from wlplan.models.optimal_action import psi_split_cost_grad
    from wlplan.models.pile import reference_pile
    from wlplan.models.window import cutout

    psi = Psi(PsiConfig(layers=0))
    with pytest.raises(TypeError, match="Linear, SiLU"):
        psi_split_cost_grad(psi)
    model = NeuralWorldModel(Phi(), psi, identity="test")
    hf = reference_pile(0)
    poses = listup(hf)[:3]
    got = model.plan_loads([hf] * 3, poses)
    with torch.no_grad():
        code = psi.encode(torch.from_numpy(np.stack([cutout(hf, p) for p in poses])))
    want = optimal_action(psi.head, code)
    assert np.array_equal(got.a_load, want.a_load)


def test_compiled_sigmoid_is_torchs_to_float32_rounding():
    """The compiled descent's sigmoid (a polynomial exp) against torch's, out to where
    both saturate."""
    from wlplan.models.optimal_action import _sigmoid

    z = np.linspace(-100.0, 100.0, 40_001, dtype=np.float32).reshape(1, -1)
    out = np.empty_like(z)
    _sigmoid(z, out, np.empty(z.shape[1], np.float32), np.empty(z.shape[1], np.int32))
    want = torch.sigmoid(torch.from_numpy(z)).numpy()
    assert np.abs(out - want).max() <= 2.5e-7
    assert out[0, 0] < 1e-30 and out[0, -1] == 1.0


@pytest.mark.parametrize("layers", [1, 2])
@pytest.mark.parametrize("weights", [(2.0, 1.0, 1.0), (2.0, 1.0, 4.0)])
def test_compiled_descent_is_the_torch_descent_to_rounding(layers, weights):
    """psi_compiled_descent (the whole descent as one compiled loop) against the torch
    loop on the same split first layer, on and off the mass clamp: the costs reached
    agree and almost every action to 1e-5, as between the torch loop's batch sizes.
    Unlike the torch loop, a row's result is the same alone as in any batch."""
    from wlplan.models.networks import PsiConfig
    from wlplan.models.neural import NeuralWorldModel
    from wlplan.models.optimal_action import psi_compiled_descent, psi_split_cost_grad

    if layers == 2:
        psi = NeuralWorldModel.load().psi
    else:
        torch.manual_seed(5)
        psi = Psi(PsiConfig(layers=1)).eval()
    prepare, split = psi_split_cost_grad(psi)
    solve = psi_compiled_descent(psi)
    rng = np.random.default_rng(7)
    h = rng.uniform(0.0, 3.0, (300, 36, 36)) * rng.uniform(0.0, 1.5, (300, 1, 1))
    h = h.astype(np.float32)
    with torch.no_grad():
        u = prepare(psi.encode(torch.from_numpy(h)))
    for nm in (NORM, dataclasses.replace(NORM, M_min=3000.0)):
        want = optimal_action(psi.head, u, weights=weights, norm=nm, cost_grad=split)
        got = solve(u, weights=weights, norm=nm)
        assert got.a_load.shape == (300, 4) and got.mtw.shape == (300, 3)
        np.testing.assert_allclose(got.cost, want.cost, rtol=1e-4)
        same = (np.abs(got.a_load - want.a_load) <= 1e-5).all(1)
        assert same.mean() >= 0.98
        # (M, T, W) to float32 rounding of the sums they are made of (ψ's output scale)
        scale = np.abs(want.mtw).max(0)
        err = np.abs(got.mtw[same] - want.mtw[same]) - 1e-4 * np.abs(want.mtw[same])
        assert (err <= 1e-5 * scale).all(), (err / scale).max(0)
        assert (got.iterations == want.iterations).mean() >= 0.97
        assert got.iterations.max() <= MAX_ITER
    alone = [solve(u[i:i + 1], weights=weights) for i in (0, 17, 299)]
    batch = solve(u, weights=weights)
    for i, one in zip((0, 17, 299), alone, strict=True):
        assert np.array_equal(one.a_load[0], batch.a_load[i])
        assert np.array_equal(one.cost[0], batch.cost[i])
