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
import math
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from wlplan.models.errors import InputError
from wlplan.models.machine import SOIL_DENSITY
from wlplan.models.mass_balance import balance_removal
from wlplan.models.networks import Phi, PhiConfig, Psi, PsiConfig, config_dict, n_params
from wlplan.models.neural_files import CONFIG_FILE, PHI_FILE, PSI_FILE
from wlplan.models.window import PHI_WINDOW

# What the run was asked to write where, and how long it took: kept out of CONFIG_FILE,
# which the model identity hashes, so equal seeds and data give equal identities.
LOG_FILE = "train_log.json"
WEIGHTS_FILES = (CONFIG_FILE, PHI_FILE, PSI_FILE, LOG_FILE)


@dataclass(frozen=True)
class TrainConfig:
    """One ``wlplan train`` run; saved next to the weights (``data`` and ``out`` in LOG_FILE,
    the rest in CONFIG_FILE)."""

    data: str  # path of the Zarr dataset (in LOG_FILE; its attributes in CONFIG_FILE)
    out: str  # folder for phi.pt, psi.pt, world_model.json, train_log.json
    seed: int = 0  # split, initialisation and batch order
    val_fraction: float = 0.1  # of the piles
    test_fraction: float = 0.1  # of the piles
    epochs_psi: int = 30  # epoch bound; patience < bound may stop sooner
    epochs_phi: int = 30
    patience: int = 30  # epochs without a better validation loss before stopping (30: the bound)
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
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise InputError(f"lr must be positive and finite, got {self.lr}")
        if not (math.isfinite(self.volume_weight) and self.volume_weight >= 0):
            raise InputError(f"volume_weight must be >= 0 and finite, got {self.volume_weight}")
        if self.seed < 0:
            raise InputError(f"seed must be non-negative, got {self.seed}")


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


def _fit(model, loss_fn, tensors, masks, cfg: TrainConfig, epochs: int, rng, log, *,
         name: str = "model", optimizer=None) -> dict:
    """Adam + cosine decay, early stopping on validation loss; keeps the best state.

    ``optimizer(params, lr=...)`` replaces Adam (examples/psi_ceiling.py --training).

    A non-finite validation loss is an InputError: the best state would then be
    the untrained initialisation, which must not be saved as a trained model.
    """
    opt = (optimizer or torch.optim.Adam)(model.parameters(), lr=cfg.lr)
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
        if not math.isfinite(history[-1]):
            raise InputError(f"{name} training diverged: validation loss {history[-1]} after "
                             f"epoch {epoch} (lr {cfg.lr}); try a smaller --lr")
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
    """Train ψ then φ on ``cfg.data``, write weights + config to ``cfg.out``; returns the report.

    The report is CONFIG_FILE's ``report``; the output path and the wall-clock
    seconds of each fit go to LOG_FILE only.
    """
    from wlplan.models.dataset import load

    check_out(cfg.out)
    torch.set_num_threads(cfg.threads)
    d = load(cfg.data)
    masks = split_by_pile(d["pile"], seed=cfg.seed, val=cfg.val_fraction, test=cfg.test_fraction)
    tr = masks["train"]
    h_psi, h_phi = torch.from_numpy(d["h_psi"]), torch.from_numpy(d["h_phi"])
    a = torch.from_numpy(d["a_load"])
    y = torch.from_numpy(d["mtw"]).float()
    dh = torch.from_numpy(d["h_phi_after"] - d["h_phi"])

    rng = _seed(cfg.seed, None)
    psi = Psi(cfg.psi)
    psi.y_mean.copy_(y[tr].mean(0))
    psi.y_std.copy_(y[tr].std(0).clamp_min(1e-6))
    log(f"psi: {n_params(psi)} parameters")
    psi_fit = _fit(psi, _psi_loss, (h_psi, a, y), masks, cfg, cfg.epochs_psi, rng, log,
                   name="psi")

    rng = _seed(cfg.seed, 1)
    phi = Phi(cfg.phi)
    phi.delta_scale.fill_(float(dh[tr].std().clamp_min(1e-4)))

    def phi_loss(m, h, a_, dh_, *, flip):
        return _phi_loss(m, h, a_, dh_, flip=flip, volume_weight=cfg.volume_weight)

    log(f"phi: {n_params(phi)} parameters")
    phi_fit = _fit(phi, phi_loss, (h_phi, a, dh), masks, cfg, cfg.epochs_phi, rng, log,
                   name="phi")

    test = {k: v[masks["test"]] for k, v in d.items()}
    train_config = _jsonable(asdict(cfg))
    # Where the data and the weights lie is not what the model is: the identity hashes
    # the dataset's own attributes (seed, sizes, simulator version) instead.
    run_log = {"out": train_config.pop("out"), "data": train_config.pop("data"),
               "seconds": {"psi": psi_fit.pop("seconds"), "phi": phi_fit.pop("seconds")}}
    report = {
        "train_config": train_config,
        "dataset": dataset_attrs(cfg.data),
        "samples": {k: int(v.sum()) for k, v in masks.items()},
        "piles": {k: sorted(int(p) for p in np.unique(d["pile"][v])) for k, v in masks.items()},
        "params": {"phi": n_params(phi), "psi": n_params(psi)},
        "fit": {"psi": psi_fit, "phi": phi_fit},
        "test": accuracy(phi, psi, test),
    }
    save(cfg.out, phi, psi, report, log=run_log)
    return report


def _seed(seed: int, net: int | None) -> np.random.Generator:
    """Seed torch (the initialisation) and return the batch-order generator of one network:
    ψ's (``net`` None: ``seed`` itself) or φ's (``net`` 1), so that each network's training
    depends on the seed, the data and its own settings only, not on the other's."""
    if net is None:
        torch.manual_seed(seed)
        return np.random.default_rng(seed)
    torch.manual_seed(int(np.random.SeedSequence([seed, net]).generate_state(1)[0]))
    return np.random.default_rng([seed, net])


def dataset_attrs(path) -> dict:
    """The attributes a dataset store records about itself (models.dataset)."""
    import zarr

    return {k: v for k, v in zarr.open_group(str(path), mode="r").attrs.items()}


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
    ``phi_balance_ceiling_rel_error_removed_volume`` is what the balance would miss
    with an exact ψ: the executed M / ρ against the volume the window loses (cuts and
    spill outside the window make them differ; examples/phi_window.py).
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
        "psi_action_rank": action_rank(mtw, d),
        **phi_figures(after, "phi_"),
        "phi_cell_mean_abs_change_m": float(np.abs(dz_true).mean()),
        **phi_figures(raw, "phi_raw_"),
        "phi_psi_mass_gap": float(relative_error(rem_raw * density, mtw[:, 0])),
        "phi_balance_ceiling_rel_error_removed_volume":
            float(relative_error(np.asarray(d["mtw"])[:, 0] / density, rem_true)),
    }


def action_rank(mtw_pred: np.ndarray, d: dict) -> dict:
    """ψ's sense of the action: per pose (samples sharing pile and step, at least 3
    actions), the rank correlation (Spearman) between predicted and executed wᵀP_load
    across its actions, averaged over the poses."""
    from wlplan.models.scenario import load_cost

    pred = load_cost(mtw_pred[:, 0], mtw_pred[:, 1], mtw_pred[:, 2])
    true = load_cost(d["mtw"][:, 0], d["mtw"][:, 1], d["mtw"][:, 2])
    keys = np.asarray(d["pile"], np.int64) * 1000 + np.asarray(d["step"], np.int64)
    rhos = []
    for k in np.unique(keys):
        rows = np.flatnonzero(keys == k)
        if len(rows) < 3:
            continue
        rp, rt = _ranks(pred[rows]), _ranks(true[rows])
        if rp.std() > 0 and rt.std() > 0:
            rhos.append(float(np.corrcoef(rp, rt)[0, 1]))
    return {"poses": len(rhos), "mean": float(np.mean(rhos)) if rhos else float("nan")}


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 of x (ties share their mean rank)."""
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(len(x))
    for v in np.unique(x):
        tie = x == v
        if tie.sum() > 1:
            r[tie] = r[tie].mean()
    return r


def check_out(out) -> None:
    """Refuse, before training, a weights folder ``out`` that :func:`save` could not replace.

    ``save`` swaps in a whole new folder, so an existing ``out`` may hold only
    WEIGHTS_FILES (anything else would be lost), and the folder it is in must be
    writable (probed by creating a temp folder there).
    """
    given, out = Path(out), Path(out).resolve()
    if out.exists():
        if not out.is_dir():
            raise InputError(f"weights folder {given}: exists and is not a folder")
        other = sorted(p.name for p in out.iterdir() if p.name not in WEIGHTS_FILES)
        if other:
            raise InputError(f"weights folder {given} holds files that are not weights "
                             f"({', '.join(other[:3])}{', ...' if len(other) > 3 else ''}); "
                             "choose an empty or new folder")
    base = next(p for p in out.parents if p.exists())
    if not base.is_dir():
        raise InputError(f"weights folder {given}: {base} exists and is not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(dir=base, prefix=".wlplan-write-probe-"))
    except OSError as exc:
        raise InputError(f"weights folder {given}: cannot write in {base} "
                         f"({exc.strerror or exc})") from None


def save(out, phi: Phi, psi: Psi, report: dict, *, log: dict | None = None) -> None:
    """Plain state dicts (load with ``weights_only=True``), one JSON of configs + report, and
    ``log`` (if given) as LOG_FILE.

    Atomic: the files are written to a sibling temp folder that then replaces
    ``out`` whole, so a failure leaves the old folder as it was. Any other file in
    an existing ``out`` is refused by :func:`check_out` rather than lost.
    """
    check_out(out)
    out = Path(out).resolve()  # a symlinked folder keeps its link
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    moved = False
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        torch.save(phi.state_dict(), tmp / PHI_FILE)
        torch.save(psi.state_dict(), tmp / PSI_FILE)
        cfg = {"phi": config_dict(phi.cfg), "psi": config_dict(psi.cfg), "report": report}
        (tmp / CONFIG_FILE).write_text(json.dumps(cfg, indent=1) + "\n")
        if log is not None:
            (tmp / LOG_FILE).write_text(json.dumps(log, indent=1) + "\n")
        # a folder cannot be renamed over a non-empty one: move the old one aside first
        if out.exists():
            os.replace(out, old)
            moved = True
        os.replace(tmp, out)
    except BaseException:
        if moved and not out.exists():
            os.replace(old, out)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(old, ignore_errors=True)


def _one_line(exc: Exception) -> str:
    """``Type: message`` of ``exc`` on one line, cut to 200 characters, for an InputError."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:200]


def load_networks(folder) -> tuple[Phi, Psi, dict]:
    """φ, ψ (eval mode) and the JSON config from a weights folder.

    A malformed file (bad JSON, unknown config keys, junk or mismatched state
    dict, NaN weights) is an InputError naming it.
    """
    folder = Path(folder)
    for name in (CONFIG_FILE, PHI_FILE, PSI_FILE):
        if not (folder / name).exists():
            raise InputError(f"world-model weights incomplete: {folder / name} not found")
    cfg = read_config(folder)
    nets = []
    for key, net, conf, file in (("phi", Phi, PhiConfig, PHI_FILE),
                                 ("psi", Psi, PsiConfig, PSI_FILE)):
        try:
            model = net(conf(**{k: tuple(v) if isinstance(v, list) else v
                                for k, v in cfg[key].items()}))
        except Exception as exc:  # missing section, unknown key, impossible sizes
            raise InputError(f"{folder / CONFIG_FILE}: not a valid {key} config "
                             f"({_one_line(exc)})") from None
        try:
            model.load_state_dict(torch.load(folder / file, weights_only=True))
        except Exception as exc:  # junk bytes, another network's state dict, a folder
            raise InputError(f"{folder / file}: not a valid {key} state dict for "
                             f"{CONFIG_FILE} ({_one_line(exc)})") from None
        if not all(torch.isfinite(t).all() for t in model.state_dict().values()
                   if t.is_floating_point()):
            raise InputError(f"{folder / file}: holds NaN or inf weights")
        nets.append(model.eval())
    return nets[0], nets[1], cfg


def read_config(folder) -> dict:
    """CONFIG_FILE of a weights folder as a dict; unreadable or bad JSON is an InputError."""
    path = Path(folder) / CONFIG_FILE
    try:
        cfg = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable JSON file ({_one_line(exc)})") from None
    if not isinstance(cfg, dict):
        raise InputError(f"{path}: not a world-model config (a JSON object expected)")
    return cfg
