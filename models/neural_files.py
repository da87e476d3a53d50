"""The neural world model as files: where its weights lie, its identity, a handle to it.

Torch-free on purpose. A coordinator whose Ray workers run the networks needs only the
model's identity (its cache keys, its results' ``world_model``), so it hashes the files
and sends the workers a :class:`NeuralModelHandle`; each worker loads the weights its
own installation ships and checks that they are the ones the coordinator named. The
coordinator then never imports torch (1.2 s of ``wlplan demo``'s start, bench_demo.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wlplan.models.digest import digest
from wlplan.models.errors import InputError

WEIGHTS_DIR = Path(__file__).parent / "weights"  # the shipped weights
CONFIG_FILE = "world_model.json"
PHI_FILE, PSI_FILE = "phi.pt", "psi.pt"
ETA = 0.1  # step length η of Eq. (11), a-units per unit of wᵀP gradient (docs/world-model.md)
REPOSE_MARGIN = 0.5  # m around the Φ window that the repose correction may change
MASS_BALANCE = "psi-mass-1"  # how expand ties φ's cut to ψ's M (part of the identity)


def model_identity(folder: Path | None = None, *, eta: float = ETA) -> str:
    """``neural-`` and 16 hex digits: SHA-256 of the weights folder's config and both
    networks' files, and of η, the repose margin and the mass-balance version (what
    ``NeuralWorldModel.load`` names the model it loads)."""
    folder = Path(WEIGHTS_DIR if folder is None else folder)
    try:
        files = [(folder / name).read_bytes() for name in (CONFIG_FILE, PHI_FILE, PSI_FILE)]
    except OSError as exc:
        raise InputError(f"cannot read the world model's weights in {folder}: "
                         f"{exc.strerror or exc} ({exc.filename})") from None
    return "neural-" + digest(*files, repr(("eta", eta, "repose_margin", REPOSE_MARGIN,
                                            "mass_balance", MASS_BALANCE)))[:16]


@dataclass(frozen=True)
class NeuralModelHandle:
    """The shipped neural model by identity; :meth:`load` makes it where it runs."""

    identity: str

    @classmethod
    def shipped(cls) -> NeuralModelHandle:
        return cls(model_identity())

    def load(self):
        """The shipped ``NeuralWorldModel`` of this installation; a RuntimeError where its
        weights are not the ones named (a node with another wlplan installed)."""
        from wlplan.models.neural import NeuralWorldModel

        model = NeuralWorldModel.load()
        if model.identity != self.identity:
            raise RuntimeError(f"this node's shipped world model is {model.identity}, the "
                               f"job's is {self.identity}: install the same wlplan on every "
                               "node")
        return model
