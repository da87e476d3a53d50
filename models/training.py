"""Training and test-set accuracy of φ and ψ (paper §4.1): seeded, split by pile, early stopping.

Samples of one pile are strongly correlated (a chain of loadings on the same
face), so the train / validation / test split is by pile seed: no pile appears
in two splits and the test figures are for faces the networks never saw.
Both networks are trained with left–right mirrored copies of each sample: the
simulator is symmetric about the dig heading, so the mirror is a free, exact
extra sample.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from models.errors import InputError
from models.machine import SOIL_DENSITY
from models.mass_balance import balance_removal
from models.networks import Phi, PhiConfig, Psi, PsiConfig, config_dict, n_params
from models.window import PHI_WINDOW

CONFIG_FILE = "world_model.json"
PHI_FILE, PSI_FILE = "phi.pt", "psi.pt"


@dataclass(frozen=True)
class TrainConfig:
    """One ``wlplan train`` run; saved whole next to the weights."""

    data: str  # path of the Zarr dataset
    out: str  # folder for phi.pt, psi.pt, world_model.json
    seed: int = 0  # split, initialisation and batch order
    val_fraction: float = 0.1  # of the piles
    test_fraction: float = 0.1  # of the piles
    epochs_psi: int = 30  # upper bound; early stopping usually ends sooner
    epochs_phi: int = 10
    patience: int = 4  # epochs without a better validation loss before stopping
    batch: int = 64
    lr: float = 1e-3  # Adam, decayed by cosine to 5 % over the epoch bound
    volume_weight: float = 5.0  # weight of φ's window-volume term against the per-cell term
    threads: int = 2  # torch intra-op threads
    phi: PhiConfig = field(default_factory=PhiConfig)
    psi: PsiConfig = field(default_factory=PsiConfig)

    def __post_init__(self) -> None:
        if not (0 < self.val_fraction < 1 and 0 < self.test_fraction < 1
                and self.val_fraction + self.test_fraction < 1):
            raise InputError("validation and test fractions must be in (0, 1), sum < 1")
        for name in ("epochs_psi", "epochs_phi", "patience", "batch", "threads"):
            if getattr(self, name) < 1:
                raise InputError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise InputError(f"lr must be positive, got {self.lr}")


def split_by_pile(piles: np.ndarray, *, seed: int, val: float, test: float) -> dict:
    """Boolean masks [N] train / val / test such that no pile is in two of them."""
    ids = np.unique(piles)
    if len(ids) < 3:
        raise InputError(f"need at least 3 piles to split by pile, the dataset has {len(ids)}")
    ids = np.random.default_rng(seed).permutation(ids)
    n_val = max(1, int(round(val * len(ids))))
    n_test = max(1, int(round(test * len(ids))))
    if n_val + n_test >= len(ids):
        n_val = n_test = 1
    parts = {"val": ids[:n_val], "test": ids[n_val:n_val + n_test], "train": ids[n_val + n_test:]}
    return {k: np.isin(piles, v) for k, v in parts.items()}


def relative_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """mean |pred − true| / mean |true| over the batch (axis 0), per trailing component."""
    return np.abs(pred - true).mean(axis=0) / np.maximum(np.abs(true).mean(axis=0), 1e-12)


# ---------------------------------------------------------------- training loops


def _batches(n: int, batch: int, rng: np.random.Generator):
    order = rng.permutation(n)
    for i in range(0, n, batch):
        yield torch.from_numpy(order[i:i + batch])


def _mirror(x: torch.Tensor, flip: torch.Tensor) -> torch.Tensor:
    """Windows [B, n, n] with the rows in ``flip`` mirrored across the heading (columns)."""
    return torch.where(flip[:, None, None], x.flip(-1), x)


def _fit(model, loss_fn, tensors, masks, cfg: TrainConfig, epochs: int, rng, log) -> dict:
    """Adam + cosine decay, early stopping on validation loss; keeps the best state."""
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs, eta_min=0.05 * cfg.lr)
    train = [t[masks["train"]] for t in tensors]
    val = [t[masks["val"]] for t in tensors]
    history = [_eval_loss(model, loss_fn, val, cfg.batch)]
    best, best_state, bad = history[0], copy.deepcopy(model.state_dict()), 0
    t0 = time.perf_counter()
    for epoch in range(1, epochs + 1):
        model.train()
        for idx in _batches(len(train[0]), cfg.batch, rng):
            flip = torch.from_numpy(rng.random(len(idx)) < 0.5)
            loss = loss_fn(model, *[t[idx] for t in train], flip=flip)
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
        history.append(_eval_loss(model, loss_fn, val, cfg.batch))
        log(f"epoch {epoch:3d}  val loss {history[-1]:.5f}  ({time.perf_counter() - t0:.0f} s)")
        if history[-1] < best:
            best, best_state, bad = history[-1], copy.deepcopy(model.state_dict()), 0
        else:
            bad += 1
            if bad >= cfg.patience:
                break
    model.load_state_dict(best_state)
    model.eval()
    return {"val_loss": history, "best_val_loss": best, "epochs": len(history) - 1,
            "seconds": time.perf_counter() - t0}


@torch.no_grad()
def _eval_loss(model, loss_fn, tensors, batch: int) -> float:
    """Mean loss over all rows (batch means weighted by batch size), no mirroring."""
    model.eval()
    n, total = len(tensors[0]), 0.0
    for i in range(0, n, batch):
        part = [t[i:i + batch] for t in tensors]
        no_flip = torch.zeros(len(part[0]), dtype=torch.bool)
        total += float(loss_fn(model, *part, flip=no_flip)) * len(part[0])
    return total / max(n, 1)


def _psi_loss(model: Psi, h, a, y, *, flip):
    pred = model.head_standard(model.encode(_mirror(h, flip)), a)
    return torch.mean((pred - (y - model.y_mean) / model.y_std) ** 2)


def _phi_loss(model: Phi, h, a, dh, *, flip, volume_weight: float = 1.0):
    h, dh = _mirror(h, flip), _mirror(dh, flip)
    err = (model.delta(h, a) - dh) / model.delta_scale
    # The window's volume change is what Φ and ψ must agree on; a per-cell loss alone
    # lets small, same-signed errors add up over 2,704 cells.
    # Weighted too strongly (50) it stalls the per-cell fit at the mean change; 5 keeps
    # both terms falling (docs/world-model.md).
    vol = err.mean(dim=(1, 2))
    return torch.mean(err**2) + volume_weight * torch.mean(vol**2)


def train(cfg: TrainConfig, *, log=print) -> dict:
    """Train ψ then φ on ``cfg.data``, write weights + config to ``cfg.out``; returns the report."""
    from models.dataset import load

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    d = load(cfg.data)
    masks = split_by_pile(d["pile"], seed=cfg.seed, val=cfg.val_fraction, test=cfg.test_fraction)
    tr = masks["train"]
    h_psi, h_phi = torch.from_numpy(d["h_psi"]), torch.from_numpy(d["h_phi"])
    a = torch.from_numpy(d["a_load"])
    y = torch.from_numpy(d["mtw"]).float()
    dh = torch.from_numpy(d["h_phi_after"] - d["h_phi"])

    psi = Psi(cfg.psi)
    psi.y_mean.copy_(y[tr].mean(0))
    psi.y_std.copy_(y[tr].std(0).clamp_min(1e-6))
    log(f"psi: {n_params(psi)} parameters")
    psi_fit = _fit(psi, _psi_loss, (h_psi, a, y), masks, cfg, cfg.epochs_psi, rng, log)

    phi = Phi(cfg.phi)
    phi.delta_scale.fill_(float(dh[tr].std().clamp_min(1e-4)))

    def phi_loss(m, h, a_, dh_, *, flip):
        return _phi_loss(m, h, a_, dh_, flip=flip, volume_weight=cfg.volume_weight)

    log(f"phi: {n_params(phi)} parameters")
    phi_fit = _fit(phi, phi_loss, (h_phi, a, dh), masks, cfg, cfg.epochs_phi, rng, log)

    test = {k: v[masks["test"]] for k, v in d.items()}
    report = {
        "train_config": _jsonable(asdict(cfg)),
        "samples": {k: int(v.sum()) for k, v in masks.items()},
        "piles": {k: sorted(int(p) for p in np.unique(d["pile"][v])) for k, v in masks.items()},
        "params": {"phi": n_params(phi), "psi": n_params(psi)},
        "fit": {"psi": psi_fit, "phi": phi_fit},
        "test": accuracy(phi, psi, test),
    }
    save(cfg.out, phi, psi, report)
    return report


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [_jsonable(v) for v in x]
    return x


# ---------------------------------------------------------------- accuracy and files


@torch.no_grad()
def accuracy(phi: Phi, psi: Psi, d: dict, *, density: float = SOIL_DENSITY) -> dict:
    """Test-set figures of the model card from sample arrays ``d`` (dataset FIELDS).

    Φ's figures are those of Φ as the world model applies it: φ, then the Φ–ψ
    mass balance (models.mass_balance) with ψ's M at the same action. The
    ``phi_raw_*`` figures are φ alone, and ``phi_psi_mass_gap`` compares φ
    alone with ψ (after the balance they agree by construction).
    """
    h_psi, h_phi = torch.from_numpy(d["h_psi"]), torch.from_numpy(d["h_phi"])
    a = torch.from_numpy(np.asarray(d["a_load"], np.float32))
    mtw = np.concatenate([psi(h_psi[i:i + 512], a[i:i + 512]).double().numpy()
                          for i in range(0, len(a), 512)]).reshape(-1, 3)
    raw = np.concatenate([phi(h_phi[i:i + 256], a[i:i + 256]).clamp_min(0).numpy()
                          for i in range(0, len(a), 256)]).reshape(-1, *h_phi.shape[1:])
    true_after, before = d["h_phi_after"], d["h_phi"]
    after = balance_removal(before, raw, mtw[:, 0] / density, cell=PHI_WINDOW.cell)
    area = PHI_WINDOW.cell**2
    vol_true = true_after.sum((1, 2)) * area
    rem_true = (before - true_after).sum((1, 2)) * area
    dz_true = true_after - before
    moved = np.abs(dz_true) > 0.01
    rel = relative_error(mtw, d["mtw"])

    def phi_figures(pred, prefix):
        rem_pred = (before - pred).sum((1, 2)) * area
        dz_pred = pred - before
        return {
            f"{prefix}rel_error_window_volume": float(relative_error(pred.sum((1, 2)) * area,
                                                                     vol_true)),
            f"{prefix}rel_error_removed_volume": float(relative_error(rem_pred, rem_true)),
            f"{prefix}cell_mae_m": float(np.abs(dz_pred - dz_true).mean()),
            f"{prefix}cell_mae_changed_m": float(np.abs(dz_pred - dz_true)[moved].mean()),
        }

    rem_raw = (before - raw).sum((1, 2)) * area
    return {
        "n": int(len(a)),
        "psi_rel_error": {"M": float(rel[0]), "T": float(rel[1]), "W": float(rel[2])},
        **phi_figures(after, "phi_"),
        "phi_cell_mean_abs_change_m": float(np.abs(dz_true).mean()),
        **phi_figures(raw, "phi_raw_"),
        "phi_psi_mass_gap": float(relative_error(rem_raw * density, mtw[:, 0])),
    }


def save(out, phi: Phi, psi: Psi, report: dict) -> None:
    """Plain state dicts (load with ``weights_only=True``) and one JSON of configs + report."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.save(phi.state_dict(), out / PHI_FILE)
    torch.save(psi.state_dict(), out / PSI_FILE)
    cfg = {"phi": config_dict(phi.cfg), "psi": config_dict(psi.cfg), "report": report}
    (out / CONFIG_FILE).write_text(json.dumps(cfg, indent=1) + "\n")


def load_networks(folder) -> tuple[Phi, Psi, dict]:
    """φ, ψ (eval mode) and the JSON config from a weights folder."""
    folder = Path(folder)
    for name in (CONFIG_FILE, PHI_FILE, PSI_FILE):
        if not (folder / name).exists():
            raise InputError(f"world-model weights incomplete: {folder / name} not found")
    cfg = json.loads((folder / CONFIG_FILE).read_text())
    phi = Phi(PhiConfig(**{k: tuple(v) if isinstance(v, list) else v
                           for k, v in cfg["phi"].items()}))
    psi = Psi(PsiConfig(**{k: tuple(v) if isinstance(v, list) else v
                           for k, v in cfg["psi"].items()}))
    phi.load_state_dict(torch.load(folder / PHI_FILE, weights_only=True))
    psi.load_state_dict(torch.load(folder / PSI_FILE, weights_only=True))
    return phi.eval(), psi.eval(), cfg
