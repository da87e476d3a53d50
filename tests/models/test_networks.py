import torch
from wlplan.models.networks import Phi, Psi, n_params


def test_phi_maps_window_and_action_to_window():
    """[B, 52, 52] and [B, 4] → [B, 52, 52]; the action matters, and rows do not mix."""
    torch.manual_seed(0)
    phi = Phi().eval()
    h, a = torch.rand(3, 52, 52), torch.rand(3, 4)
    with torch.no_grad():
        out = phi(h, a)
        assert out.shape == (3, 52, 52)
        assert (phi(h, 1.0 - a) - out).abs().max() > 1e-4  # a_load changes the prediction
        alone = phi(h[1:2], a[1:2])
    assert torch.allclose(alone, out[1:2], atol=1e-6)  # a row's answer is its own


def test_psi_encoder_is_a_separate_branch():
    """One code per window serves any number of actions (the descent relies on it): the
    code does not see a_load, and the head on a reused code gives ψ's answer."""
    torch.manual_seed(0)
    psi = Psi().eval()
    h = torch.rand(5, 36, 36)
    a1, a2 = torch.rand(5, 4), torch.rand(5, 4)
    with torch.no_grad():
        code = psi.encode(h)
        assert code.shape == (5, psi.cfg.code)
        assert torch.allclose(psi(h, a2), psi.head(code, a2), atol=1e-6)
        assert (psi(h, a1) - psi(h, a2)).abs().max() > 1e-4  # the head does use a_load
        assert torch.allclose(psi.head(code[2:3], a1[2:3]), psi(h, a1)[2:3], atol=1e-6)


def test_psi_is_differentiable_in_a_load():
    psi = Psi()
    a = torch.rand(4, 4, requires_grad=True)
    psi.head(psi.encode(torch.rand(4, 36, 36)), a).sum().backward()
    assert a.grad is not None and torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0


def test_networks_are_small_for_cpu():
    assert n_params(Phi()) < 1_000_000 and n_params(Psi()) < 1_000_000


def test_state_dict_round_trips_with_weights_only(tmp_path):
    psi = Psi()
    torch.save(psi.state_dict(), tmp_path / "psi.pt")
    other = Psi()
    other.load_state_dict(torch.load(tmp_path / "psi.pt", weights_only=True))
    h, a = torch.rand(2, 36, 36), torch.rand(2, 4)
    assert torch.equal(psi(h, a), other(h, a))
