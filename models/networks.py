"""The world model's networks φ and ψ (paper §4.1, Eqs. 5–6), sized for CPU inference.

Both take heights in metres and ``a_load`` in ``[0,1]^4`` and carry their own
input/target normalisation as buffers, so a state dict alone reproduces the
model. Swish (SiLU) everywhere, as in the paper: it also makes ψ smooth in
``a_load``, which the gradient descent of Eq. (11) needs.

* :class:`Phi` — encoder–decoder (U-Net: skips keep the untouched part of the
  window exact) predicting the height *change* of the 52×52 window; ``forward``
  returns the new window ``h + Δh``.
* :class:`Psi` — three strided convolutions encode the 36×36 window
  (:meth:`Psi.encode`, once per dig pose), an MLP maps code + ``a_load`` to
  (M kg, T s, W J) (:meth:`Psi.head`, once per optimisation step).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class PhiConfig:
    """Channel widths of φ, finest level first (each level halves the grid)."""

    widths: tuple[int, ...] = (8, 16, 32, 64)
    n: int = 52  # window cells per side
    h_scale: float = 1.0  # m; heights are fed as h / h_scale


@dataclass(frozen=True)
class PsiConfig:
    """Sizes of ψ: encoder channels, code length, MLP width and depth."""

    channels: tuple[int, int, int] = (8, 16, 16)
    code: int = 64
    hidden: int = 32
    layers: int = 2  # hidden layers of the MLP head
    n: int = 36  # window cells per side
    h_scale: float = 1.0  # m


def config_dict(cfg) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.SiLU(),
        nn.Conv2d(c_out, c_out, 3, padding=1), nn.SiLU(),
    )


class Phi(nn.Module):
    """φ: local window [B, 52, 52] m and a_load [B, 4] → new window [B, 52, 52] m (Eq. 5)."""

    def __init__(self, cfg: PhiConfig = PhiConfig()):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        # a_load enters twice: as constant input planes (local effect of the cut) and
        # at the coarsest level (how far the bucket reaches, a global effect).
        self.down = nn.ModuleList(
            [_block(5, w[0])] + [_block(w[i - 1], w[i], 2) for i in range(1, len(w))]
        )
        self.film = nn.Sequential(nn.Linear(4, 64), nn.SiLU(), nn.Linear(64, 2 * w[-1]))
        self.up = nn.ModuleList(
            [nn.ConvTranspose2d(w[i], w[i - 1], 2, stride=2) for i in range(len(w) - 1, 0, -1)]
        )
        self.merge = nn.ModuleList(
            [_block(2 * w[i - 1], w[i - 1]) for i in range(len(w) - 1, 0, -1)]
        )
        self.out = nn.Conv2d(w[0], 1, 1)
        self.register_buffer("delta_scale", torch.tensor(0.1))  # m, std of Δh in training

    def delta(self, h: torch.Tensor, a_load: torch.Tensor) -> torch.Tensor:
        """Predicted height change Δh [B, 52, 52] m for windows h [B, 52, 52] m."""
        b, n, _ = h.shape
        a = 2.0 * a_load.to(h.dtype) - 1.0
        x = torch.cat([(h / self.cfg.h_scale)[:, None], a[:, :, None, None].expand(b, 4, n, n)], 1)
        skips = []
        for i, blk in enumerate(self.down):
            x = blk(x)
            if i < len(self.down) - 1:
                skips.append(x)
        gamma, beta = self.film(a).chunk(2, dim=1)
        x = x * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]
        for up, merge in zip(self.up, self.merge, strict=True):
            s = skips.pop()
            x = up(x)[:, :, : s.shape[2], : s.shape[3]]  # 13 → 7 → 14: crop to the skip
            x = merge(torch.cat([x, s], 1))
        return self.out(x)[:, 0] * self.delta_scale

    def forward(self, h: torch.Tensor, a_load: torch.Tensor) -> torch.Tensor:
        return h + self.delta(h, a_load)


class Psi(nn.Module):
    """ψ: window [B, 36, 36] m and a_load [B, 4] → (M kg, T s, W J) [B, 3] (Eq. 6)."""

    def __init__(self, cfg: PsiConfig = PsiConfig()):
        super().__init__()
        self.cfg = cfg
        c = cfg.channels
        side = -(-cfg.n // 8)  # three stride-2 convolutions: 36 → 18 → 9 → 5
        self.encoder = nn.Sequential(
            nn.Conv2d(1, c[0], 5, stride=2, padding=2), nn.SiLU(),
            nn.Conv2d(c[0], c[1], 3, stride=2, padding=1), nn.SiLU(),
            nn.Conv2d(c[1], c[2], 3, stride=2, padding=1), nn.SiLU(),
            nn.Flatten(), nn.Linear(c[2] * side * side, cfg.code), nn.SiLU(),
        )
        layers, width = [], cfg.code + 4
        for _ in range(cfg.layers):
            layers += [nn.Linear(width, cfg.hidden), nn.SiLU()]
            width = cfg.hidden
        self.mlp = nn.Sequential(*layers, nn.Linear(width, 3))
        # Targets are standardised per component; these buffers undo it.
        self.register_buffer("y_mean", torch.tensor([4000.0, 10.0, 4e5]))
        self.register_buffer("y_std", torch.tensor([1000.0, 3.0, 1e5]))

    def encode(self, h: torch.Tensor) -> torch.Tensor:
        """Code [B, code] of windows h [B, 36, 36] m; independent of a_load (paper Fig. 3)."""
        return self.encoder((h / self.cfg.h_scale)[:, None])

    def head_standard(self, code: torch.Tensor, a_load: torch.Tensor) -> torch.Tensor:
        """Standardised (M, T, W) [B, 3]: the training target's scale."""
        return self.mlp(torch.cat([code, 2.0 * a_load.to(code.dtype) - 1.0], 1))

    def head(self, code: torch.Tensor, a_load: torch.Tensor) -> torch.Tensor:
        """(M kg, T s, W J) [B, 3] from codes [B, code] and a_load [B, 4]."""
        return self.y_mean + self.y_std * self.head_standard(code, a_load)

    def forward(self, h: torch.Tensor, a_load: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(h), a_load)


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
