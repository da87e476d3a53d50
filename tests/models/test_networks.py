import torch

from models.networks import Phi, Psi, n_params


def test_phi_maps_window_and_action_to_window():
    torch.manual_seed(0)
    phi = Phi()
    h, a = torch.rand(3, 52, 52), torch.rand(3, 4)
    out = phi(h, a)
    assert out.shape == (3, 52, 52)
    assert torch.allclose(out, h + phi.delta(h, a))


def test_psi_encoder_is_a_separate_branch():
    torch.manual_seed(0)
    psi = Psi()
    h, a = torch.rand(5, 36, 36), torch.rand(5, 4)
    code = psi.encode(h)
    assert code.shape == (5, psi.cfg.code)
    assert torch.allclose(psi(h, a), psi.head(code, a))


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
