"""Soil, geometry, the reference simulator, world models and V-turns (no Ray, no search)."""

from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.scenario import DIG_REGION, RECEIVER_POSE, Normalisation, Region, load_cost
from wlplan.models.simulator import A_LOAD_INITIAL, LoadingResult, simulate
from wlplan.models.window import PHI_WINDOW, PSI_WINDOW, cutout, replace
from wlplan.models.world_model import LoadPrediction, OracleWorldModel, WorldModel

__all__ = [
    "A_LOAD_INITIAL", "DIG_REGION", "PHI_WINDOW", "PSI_WINDOW", "RECEIVER_POSE",
    "Heightfield", "InputError", "LoadPrediction", "LoadingResult", "NeuralWorldModel",
    "Normalisation", "OracleWorldModel", "Region", "VTurnTable", "WorldModel", "cutout",
    "listup", "load_cost", "reference_pile", "replace", "simulate", "vturn_cost",
]


def __getattr__(name):
    # PyTorch and SciPy's optimisers are heavy imports: load them on first use only.
    if name == "NeuralWorldModel":
        from wlplan.models.neural import NeuralWorldModel

        return NeuralWorldModel
    if name == "VTurnTable":
        from wlplan.models.vturn_table import VTurnTable

        return VTurnTable
    if name == "vturn_cost":
        from wlplan.models.vturn import vturn_cost

        return vturn_cost
    raise AttributeError(f"module 'models' has no attribute {name!r}")
