"""The neural world model behind the :class:`~models.world_model.WorldModel` interface (§4.1).

``expand`` is Φ of Eq. (5): ``cutout`` → φ → the Φ–ψ mass balance
(:mod:`models.mass_balance`: the cut is rescaled so the window loses ψ's
M / ρ) → ``replace``, then a repose correction of the written-back area (the
networks do not know that gravel cannot stand steeper than 32°, and open-loop
rollouts would otherwise pile up small over-steep errors). ``predict_loads`` is
ψ of Eq. (6), ``plan_loads`` adds the optimal action of Eq. (10).

Candidates of one search state share a pile object; windows and ψ codes are
computed once per distinct (pile, pose) and scattered back.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield
from wlplan.models.machine import SOIL_DENSITY
from wlplan.models.mass_balance import balance_removal
from wlplan.models.neural_files import (  # noqa: F401 - re-exported
    MASS_BALANCE,
    REPOSE_MARGIN,
    WEIGHTS_DIR,
    model_identity,
)
from wlplan.models.optimal_action import (
    ETA,
    autograd_cost_grad,
    optimal_action,
    psi_compiled_descent,
    psi_split_cost_grad,
)
from wlplan.models.repose import relax
from wlplan.models.scenario import NORMALISATION, WEIGHTS, Normalisation
from wlplan.models.training import load_networks
from wlplan.models.window import (
    PHI_WINDOW,
    PSI_WINDOW,
    cutouts,
    footprint,
    replace_heights,
    windows_record,
)
from wlplan.models.world_model import LoadPrediction, check_batch


class NeuralWorldModel:
    """φ and ψ as a batched world model; ``NeuralWorldModel.load()`` gives the shipped one."""

    def __init__(self, phi, psi, *, identity: str, eta: float = ETA):
        self.phi, self.psi = phi.eval(), psi.eval()
        self.eta = eta
        self._identity = identity
        # Inference copies in channels-last layout: oneDNN's convolutions on these few
        # channels run 10-40 % faster in it (docs/benchmarks.md, bench_floor).
        self._phi = _channels_last(self.phi)
        self._encoder = _channels_last(self.psi.encoder)
        self._descent = _descent(self.psi)

    def __getstate__(self) -> dict:
        # the networks travel (to Ray workers, say); the inference copies and the descent's
        # closures are rebuilt from them on arrival
        return {"phi": self.phi, "psi": self.psi, "identity": self._identity, "eta": self.eta}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["phi"], state["psi"], identity=state["identity"], eta=state["eta"])

    @classmethod
    def load(cls, folder=None, *, eta: float = ETA) -> NeuralWorldModel:
        """The model in ``folder`` (default: the shipped ``models/weights``); weights whose
        training data records other window sizes or placements than this code cuts are
        refused (an InputError)."""
        folder = Path(WEIGHTS_DIR if folder is None else folder)
        phi, psi, cfg = load_networks(folder)
        report = cfg.get("report")
        data = report.get("dataset") if isinstance(report, dict) else None
        trained = data.get("windows") if isinstance(data, dict) else None
        if trained is not None and trained != windows_record():
            raise InputError(f"{folder}: trained on windows {trained}, this model cuts "
                             f"{windows_record()}: retrain it with `wlplan train`")
        return cls(phi, psi, identity=model_identity(folder, eta=eta), eta=eta)

    @property
    def identity(self) -> str:
        return self._identity

    def plan_loads(self, piles, poses, *, weights=WEIGHTS,
                   norm: Normalisation = NORMALISATION) -> LoadPrediction:
        piles, poses, _ = check_batch(piles, poses)
        keys, inverse = _distinct(piles, poses)
        prepare, solve = self._descent
        u = prepare(self._encode(_windows(piles, poses, keys, PSI_WINDOW)))
        res = solve(u, weights=weights, norm=norm, eta=self.eta)
        mtw = res.mtw[inverse]
        return LoadPrediction(res.a_load[inverse], mtw[:, 0], mtw[:, 1], mtw[:, 2])

    def predict_loads(self, piles, poses, a_load) -> LoadPrediction:
        piles, poses, a_load = check_batch(piles, poses, a_load)
        keys, inverse = _distinct(piles, poses)
        code = self._encode(_windows(piles, poses, keys, PSI_WINDOW))[inverse]
        with torch.inference_mode():
            mtw = self.psi.head(code, torch.from_numpy(a_load).float()).double().numpy()
        return LoadPrediction(a_load, mtw[:, 0], mtw[:, 1], mtw[:, 2])

    def expand(self, piles, poses, a_load) -> list[Heightfield]:
        piles, poses, a_load = check_batch(piles, poses, a_load)
        h = cutouts(piles, poses, PHI_WINDOW)
        with torch.inference_mode():
            new = self._phi(torch.from_numpy(h), torch.from_numpy(a_load).float())
        removed = self.predict_loads(piles, poses, a_load).mass / SOIL_DENSITY
        new = balance_removal(h, new.clamp_min(0.0).numpy(), removed, cell=PHI_WINDOW.cell)
        return [_write_back(hf, p, w, b)
                for hf, p, w, b in zip(piles, poses, new, h, strict=True)]

    def _encode(self, windows: np.ndarray) -> torch.Tensor:
        """ψ's codes [B, code] of windows [B, 36, 36] m (``Psi.encode`` on the fast copy)."""
        with torch.inference_mode():
            h = torch.from_numpy(windows)[:, None] / self.psi.cfg.h_scale
            return self._encoder(h.contiguous(memory_format=torch.channels_last))


def keep_heap_pages(*, mmap_mb: int = 32, trim_mb: int = 128) -> bool:
    """Serve the networks' large activations from glibc's heap instead of fresh mmaps.

    φ's 52×52 activations are ~5 MB per layer at 64 states, above glibc's mmap
    threshold, so each call maps fresh pages and faults every one of them in (≈ 3,000
    faults per φ call, ≈ 15 % of its time); and with the default trim threshold the
    heap's free top goes back to the OS after each call. Raising both keeps up to
    ``trim_mb`` of freed heap for the next call (a worker still hands it back once a
    second, ``workers.actor``). Process-wide: called once at start-up by whatever runs
    the networks. Returns whether the allocator took the settings (glibc only).
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's mallopt parameters
        return bool(libc.mallopt(m_mmap_threshold, mmap_mb << 20)
                    and libc.mallopt(m_trim_threshold, trim_mb << 20))
    except (OSError, AttributeError):
        return False


COMPILED_WIDTH = 64  # widest ψ head the compiled descent runs (below: the torch loop's)


def _descent(psi) -> tuple:
    """``(prepare, solve)``: ``solve(prepare(code), weights=, norm=, eta=) → OptimalAction``.

    For a head of Linear and SiLU layers, the descent on the split first layer
    (:func:`psi_split_cost_grad`): compiled (:func:`psi_compiled_descent`) for a head
    at most :data:`COMPILED_WIDTH` wide, else the torch loop, whose matrix products win
    on wider layers (the compiled loop's row-by-row products are slower than MKL's at
    width 128); the torch loop also where Numba is missing. Any other head:
    :func:`optimal_action` by autograd."""
    try:
        prepare, cost_grad = psi_split_cost_grad(psi)
    except TypeError:
        prepare, cost_grad = (lambda code: code), autograd_cost_grad(psi.head)
    else:
        compiled = psi_compiled_descent(psi)
        if compiled is not None and psi.mlp[0].out_features <= COMPILED_WIDTH:
            return prepare, compiled

    def solve(u, *, weights, norm, eta):
        return optimal_action(psi.head, u, weights=weights, norm=norm, eta=eta,
                              cost_grad=cost_grad)

    return prepare, solve


def _channels_last(module: torch.nn.Module) -> torch.nn.Module:
    """An inference copy of ``module``: channels-last weights, SiLUs in place (a SiLU
    follows a convolution or a linear layer whose output nothing else reads; in place
    it gives the same numbers without a fresh buffer per layer)."""
    fast = copy.deepcopy(module).to(memory_format=torch.channels_last).eval()
    for m in fast.modules():
        if isinstance(m, torch.nn.SiLU):
            m.inplace = True
    return fast


def _distinct(piles, poses) -> tuple[list[int], np.ndarray]:
    """First row of each distinct (pile object, pose) and, per row, its index among them."""
    first: dict = {}
    inverse = np.empty(len(poses), np.int64)
    for i, (hf, p) in enumerate(zip(piles, poses, strict=True)):
        inverse[i] = first.setdefault((id(hf), p.tobytes()), len(first))
    keys = [0] * len(first)
    for i in range(len(poses) - 1, -1, -1):
        keys[inverse[i]] = i
    return keys, inverse


def _windows(piles, poses, rows, spec) -> np.ndarray:
    """Windows [len(rows), n, n] m at the given batch rows."""
    return cutouts([piles[i] for i in rows], poses[rows], spec)


def _write_back(hf: Heightfield, pose, window: np.ndarray, before: np.ndarray) -> Heightfield:
    """``replace`` the predicted window (``before``: the window as cut out), then relax
    its area to the angle of repose."""
    z = replace_heights(hf, pose, window, PHI_WINDOW, before=before)
    if z is None:
        return hf
    iy0, iy1, ix0, ix1 = footprint(hf, pose, PHI_WINDOW, margin=REPOSE_MARGIN)
    box, _ = relax(z[iy0:iy1, ix0:ix1].astype(np.float64), cell=hf.cell)
    # replace changes cells inside the window's footprint only, which the relaxed box
    # holds: outside it the child is its parent, so only the box is checked
    return hf.with_box(iy0, ix0, np.maximum(box, 0.0).astype(np.float32))
