"""The direct V-turn model: a dig pose's two V-turns, optimised and integrated."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from wlplan.models.scenario import RECEIVER_POSE
from wlplan.models.vturn.dynamics import check_mass, path_time_work
from wlplan.models.vturn.params import DEFAULT_PARAMS, VTurnParams
from wlplan.models.vturn.paths import VTurnPath, vturn_paths


class VTurnCost(NamedTuple):
    """Direct-model result for one dig pose: seconds and joules, and the paths."""

    t1: float  # s, V-turn-1 duration
    w1: float  # J, V-turn-1 engine work for traction (through the driveline)
    t2: float  # s, V-turn-2 duration
    w2: float  # J, V-turn-2 engine work for traction (through the driveline)
    details: VTurnDetails


@dataclass(frozen=True)
class VTurnDetails:
    v1: VTurnPath  # dump → V1 → dig
    v2: VTurnPath  # dig → V2 → dump
    mass: float  # kg, load carried on V-turn-2
    params: VTurnParams = field(repr=False)



def vturn_cost(dig_pose, *, mass: float = 0.0, dump_pose=RECEIVER_POSE,
               p: VTurnParams = DEFAULT_PARAMS) -> VTurnCost:
    """Direct V-turn model for one dig pose (x m, y m, θ rad): optimise, then integrate.

    mass is the load in kg carried on V-turn-2 (V-turn-1 runs empty).
    Costs a few tens of milliseconds (compiled); the search uses models.vturn_table.
    """
    mass = check_mass(mass)
    v1, v2 = vturn_paths(dig_pose, dump_pose, p=p)
    t1, w1 = path_time_work(v1, 0.0, approach_end=True, p=p)
    t2, w2 = path_time_work(v2, mass, approach_end=False, p=p)
    return VTurnCost(t1, w1, t2, w2, VTurnDetails(v1=v1, v2=v2, mass=mass, params=p))

