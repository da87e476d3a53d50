"""The V-turn transport model (paper §4.2, SPEC §3): paths, dynamics, time and work.

A loading cycle drives twice between the receiver (dump) and the pile (dig):

- **V-turn-1**: reverse out from the dump to the switch-back point ``x_V1``,
  then drive forward to the dig point.
- **V-turn-2**: reverse out of the pile from the dig point to ``x_V2``, then
  drive forward to the dump.

Both have the same shape, a *reverse leg* from the start pose to a switch-back
pose and a *forward leg* from there to the end pose, so one function builds
both. Each leg is a cubic B-spline piece whose six control points solve the
Maekawa-style 6x6 system of the paper (position, first derivative ``α·d`` and a
zero second derivative at both ends). Spline pieces are parametrised in the
direction of *travel*, so the travel directions ``d`` are:

=====================  ==========================  ==========================
leg                    d0 (at its start)           d1 (at its end)
=====================  ==========================  ==========================
reverse, start → sw    ``-h(start)``               ``-h(sw)``
forward, sw → end      ``+h(sw)``                  ``+h(end)``
=====================  ==========================  ==========================

where ``h(θ) = (cos θ, sin θ)`` is the machine heading. The machine heading at
the switch-back is shared by both legs (the direction condition of the paper);
the path itself has a cusp there because the machine changes gear. The
switch-back pose minimises Eq. (curve energy and distance) with Powell's
method, inside a square box placed behind the start pose: once per sector of
switch-back headings (the *branches*: different V shapes), and the branch with
the lowest objective is the V-turn.

Time and work come from integrating ``M_tot dv/dt = f − μ_r M_tot g``
(paper Eq. acc_model, with ``C_r = μ_r M_tot g``) along each leg from rest to
rest; the work is what the engine spends on that traction through the torque
converter and gearbox (:mod:`models.driveline`). Everything here is a pure
function of arrays and floats; the look-up table over dig poses lives in
:mod:`models.vturn_table`.

Modules: ``params`` (every setting), ``paths`` (splines, switch-back box and
branches), ``optimiser`` (the compiled objective and Powell method), ``dynamics``
(legs integrated rest to rest), ``direct`` (:func:`vturn_cost`).
"""

from wlplan.models.vturn.direct import VTurnCost, VTurnDetails, vturn_cost
from wlplan.models.vturn.dynamics import LegProfile, leg_profile, leg_time_work, path_time_work
from wlplan.models.vturn.params import BRAKE_DECEL, DEFAULT_PARAMS, MODEL_VERSION, VTurnParams
from wlplan.models.vturn.paths import (
    VTurnPath,
    best_branch,
    dump_machine_pose,
    spline_control_points,
    switchback_box,
    vturn_branches,
    vturn_paths,
    vturn_paths_branches,
)

__all__ = [
    "BRAKE_DECEL", "DEFAULT_PARAMS", "MODEL_VERSION", "LegProfile", "VTurnCost", "VTurnDetails",
    "VTurnParams", "VTurnPath", "best_branch", "dump_machine_pose", "leg_profile",
    "leg_time_work", "path_time_work", "spline_control_points", "switchback_box",
    "vturn_branches", "vturn_cost", "vturn_paths", "vturn_paths_branches",
]
