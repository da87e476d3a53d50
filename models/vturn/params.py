"""Every setting of the V-turn model (paper §4.2, SPEC §3); the look-up table hashes them all."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from wlplan.models import driveline, machine
from wlplan.models.errors import InputError

# Bumped whenever the model's maths changes in a way no parameter captures, so a table
# built by other code is recognised as stale (see models.vturn_table).
MODEL_VERSION = "vturn-3"

# Constant deceleration of the braking phase into every stop (paper: "a constant
# brake force"; it gives no value). 1.5 m/s² ≈ 0.15 g is a firm but routine
# operator stop on gravel: well inside the service-brake capability that
# ISO 3450 demands of earth-moving machines, and about what a loader needs to
# stop from 8 km/h in the ~1.6 m it usually has when it reaches the pile.
BRAKE_DECEL = 1.5  # m/s², assumption (see docs/vturn.md)


@dataclass(frozen=True)
class VTurnParams:
    """Every setting of the V-turn model; the look-up table hashes all of them.

    Defaults are the paper's (§4.2) unless a comment says otherwise.
    """

    # --- paths (paper §4.2) ---
    mag_dump: float = 10.0  # m per unit s, |dC/ds| at the dump point
    mag_dig: float = 30.0  # m per unit s, |dC/ds| at the dig point
    mag_v1: float = 5.0  # m per unit s, |dC/ds| at the switch-back of V-turn-1
    mag_v2: float = 5.0  # m per unit s, |dC/ds| at the switch-back of V-turn-2
    gamma: tuple[float, float, float] = (10.0, 10.0, 1.0)  # weights on Σκ²Δs, Σκ'²Δs, ΣΔs
    box_offset: float = 5.0  # m, l1: gap from the start pose to the near edge of the box
    box_side: float = 10.0  # m, l2: side of the square switch-back box
    n_objective: int = 64  # midpoint samples per piece for the objective sums
    n_length: int = 512  # midpoint samples per piece for the final arc length
    # --- optimiser (SciPy Powell) ---
    xtol: float = 1e-4  # Powell tolerance on the search coordinates (sin-mapped, ~rad)
    ftol: float = 1e-9  # Powell relative tolerance on the objective
    maxfev: int = 4000  # evaluations per Powell run (checked once per iteration)
    sectors: int = 12  # switch-back heading sectors (branches), 30° each
    scan: tuple[int, int] = (5, 5)  # start scan per sector: points along box a, box b
    dump_heading_offset: float = math.pi  # rad, machine heading at dump = receiver θ + this
    # --- dynamics ---
    dt: float = 0.01  # s, integration step (paper: 10 ms)
    v_cruise: float = 8.0 / 3.6  # m/s, target speed forward and reverse (paper: 8.0 km/h)
    v_approach: float = 11.4 / 3.6  # m/s, target in the last approach_len before the dig point
    approach_len: float = 5.0  # m
    throttle_rate: float = machine.THROTTLE_RATE  # 1/s, max throttle increase rate
    throttle_tau: float = 0.5  # s, speed-controller time constant (assumption)
    mass_vehicle: float = machine.MASS_VEHICLE  # kg
    engine_power: float = machine.ENGINE_POWER  # W, rated engine power
    v_couple: float = driveline.V_COUPLE_TRAVEL  # m/s, converter speed ratio 1 (2nd gear)
    stall_ratio: float = driveline.STALL_RATIO  # -, converter stall torque ratio
    coupling: float = driveline.COUPLING  # -, converter coupling point
    gear_eff: float = driveline.GEAR_EFF  # -, gearbox, axles and final drives
    traction_max: float = machine.TRACTION_MAX  # N, adhesion-limited tractive effort
    rolling_coeff: float = machine.ROLLING_COEFF  # -, μ_r
    g: float = machine.G  # m/s²
    brake_decel: float = BRAKE_DECEL  # m/s²
    model_version: str = MODEL_VERSION

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if isinstance(value, str):
                continue
            values = value if isinstance(value, tuple) else (value,)
            if not all(math.isfinite(v) for v in values):
                raise InputError(f"V-turn parameter {name} must be finite, got {value}")
        positive = (
            "mag_dump mag_dig mag_v1 mag_v2 box_offset box_side dt v_cruise v_approach "
            "throttle_rate throttle_tau mass_vehicle engine_power v_couple stall_ratio coupling "
            "gear_eff traction_max g brake_decel "
            "xtol ftol n_objective n_length maxfev sectors"
        ).split()
        bad = [n for n in positive if not getattr(self, n) > 0]
        if bad:
            raise InputError(f"V-turn parameters must be positive: {', '.join(bad)}")
        if self.rolling_coeff < 0 or self.approach_len < 0 or min(self.gamma) < 0:
            raise InputError("rolling_coeff, approach_len and gamma must be >= 0")
        if len(self.scan) != 2 or min(self.scan) < 1:
            raise InputError(f"scan needs two counts >= 1, got {self.scan}")

    def as_dict(self) -> dict:
        """All fields as JSON-ready values (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


DEFAULT_PARAMS = VTurnParams()
