"""Reference loading simulator: one automatic bucket filling in a gravel heightfield.

Stands in for the paper's DEM simulator (SPEC §3, §6); the equations, every
parameter and its source are in ``docs/simulator.md``. In short: the loader
drives its bucket into the pile with tyre traction (less on loose spoil)
against the soil's resistance (the Fundamental Earthmoving Equation with its
surcharge term, side crescents loaded by any flanks, side-plate friction and
the filling resistance of the load); an admittance controller lifts the boom
and curls the bucket as the sensed dig force rises, at rates the hydraulic
power left over by the driveline allows; soil enters continuously with the
edge's travel; what the bucket cannot retain runs off as spill, which lands on
the floor in front of the face as an apron; and the disturbed area settles at
the dynamic angle of repose.

Soil bookkeeping is done on the global grid's own cells (no resampling), so
pile volume before = pile volume after + bucket volume to float rounding.
The digging dynamics are in :mod:`models.digging`, compiled once.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
from wlplan.models import driveline
from wlplan.models import machine as mc
from wlplan.models.digging import TRACE, Kernel, dig
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield, check_pose
from wlplan.models.repose import settle

# Part of every identity computed from the simulator's answers (datasets, world models,
# search keys, results), so nothing computed against another version is reused.
SIM_VERSION = "sim-2"

A_LOAD_INITIAL = (1.0, 0.0, 0.5, 0.5)  # paper §4.1.1: thrust deep, little or no lift

_LANE = 0.1  # m, lane width of the bucket-frame surface samples
_DU = 0.05  # m, along-track spacing of the surface samples
_U_BACK = 3.4  # m of samples behind the dig point (the front tyres start there)
_U_AHEAD = 7.0  # m of samples ahead of it (beyond the crowd limit, for the forces there)


def earthmoving_n_gamma(alpha_deg: float, phi_deg: float, delta_deg: float) -> tuple[float, float]:
    """Cohesionless FEE factor N_γ and failure angle β [deg] minimising it (Reece 1964).

    ``N_γ = (cot α + cot β) / (2 (cos(α+δ) + sin(α+δ) cot(β+φ)))``, SPEC §6.
    """
    a, p, d = (math.radians(v) for v in (alpha_deg, phi_deg, delta_deg))
    beta = np.radians(np.linspace(5.0, 85.0, 1601))
    den = math.cos(a + d) + math.sin(a + d) / np.tan(beta + p)
    n = (1 / math.tan(a) + 1 / np.tan(beta)) / (2 * np.maximum(den, 1e-12))
    n = np.where(den > 0, n, np.inf)
    i = int(np.argmin(n))
    return float(n[i]), float(np.degrees(beta[i]))


@dataclass(frozen=True)
class SimParams:
    """Every constant of the reference simulator (units and sources in docs/simulator.md)."""

    # soil
    density: float = mc.SOIL_DENSITY  # kg/m³ (SPEC §2)
    phi_deg: float = 38.0  # internal friction of dense gravel, deg (McKyes 1985: 35–45°)
    delta_deg: float = 25.0  # soil–steel friction, deg (SPEC §6)
    rake_deg: float = 60.0  # effective rake of the bucket lip, deg (loader buckets 45–60°)
    crescent: float = 0.6  # Godwin–Spoor side-crescent factor κ (SPEC §6)
    repose_deg: float = mc.REPOSE_ANGLE_DEG  # static angle of repose, deg (SPEC §2)
    settle_deg: float = 30.0  # dynamic angle a disturbed slope comes to rest at, deg
    # machine and tyres
    mass: float = mc.MASS_VEHICLE  # kg
    traction_firm: float = mc.TRACTION_COEFF  # -, tyre traction on the firm floor
    traction_loose: float = 0.36  # -, on loose gravel (Caterpillar handbook)
    rolling: float = mc.ROLLING_COEFF  # μ_r on the firm floor (paper §4.2)
    rolling_loose: float = 0.10  # μ_r on loose sand and gravel (Caterpillar handbook)
    loose_depth: float = 0.15  # m of spoil under the tyres that counts as fully loose
    climb_share: float = 0.5  # -, share of the weight raised when the front tyres climb
    axle_back: float = 1.5  # m, front axle behind the boom pivot
    tyre_track: float = 1.9  # m, distance between the front tyres' centres
    tyre_width: float = 0.5  # m
    throttle_rate: float = mc.THROTTLE_RATE  # 1/s
    v_dig: float = 1.0  # m/s (3.6 km/h) entry speed into the pile
    # driveline and hydraulics (first gear while digging)
    engine_power: float = mc.ENGINE_POWER  # W
    v_couple: float = driveline.V_COUPLE_DIG  # m/s at converter speed ratio 1, 1st gear
    stall_ratio: float = driveline.STALL_RATIO  # -
    coupling: float = driveline.COUPLING  # -
    gear_eff: float = driveline.GEAR_EFF  # -
    hydraulic_eff: float = 0.75  # -, pump, valves and cylinders
    lift_rate: float = 0.20  # m/s, most boom-pivot rise the controller commands while digging
    raise_rate: float = 0.40  # m/s, boom-pivot rise at breakout (loaded, full pump flow)
    curl_rate: float = 0.35  # rad/s, pump-flow limit of the curl (≈ 20 °/s)
    # bucket
    width: float = mc.BUCKET_WIDTH  # m
    capacity: float = mc.BUCKET_CAPACITY  # m³ heaped, retained at the carry attitude
    capacity_dig: float = 0.6  # m³ retained at the digging attitude (mouth facing forward)
    radius: float = mc.BUCKET_RADIUS  # m, pivot to cutting edge
    mouth: float = 0.9  # m, height of the opening above the cutting edge
    edge_angle0_deg: float = -30.0  # deg, edge below the pivot at the start (floor level)
    curl_max_deg: float = 90.0  # deg of curl from digging to carry
    bucket_mass: float = mc.BUCKET_ASSEMBLY_MASS  # kg lifted with the load
    load_arm: float = 0.5  # -, load centre's curl arm as a share of the radius
    wall_length: float = 1.0  # m, side plates behind the cutting edge
    clearance: float = 0.15  # m the edge rises above the soil ahead at breakout
    # controller (docs/simulator.md, "Controller"): thresholds and spans as fractions of
    # F_ref, each a_load component mapped linearly onto a bounded range
    lift_lo: float = 0.65  # -, lift threshold at p1 = 0 (p1 = 1: F_ref, never reached)
    curl_lo: float = 0.2  # -, curl threshold at p3 = 0
    curl_hi: float = 0.5  # -, curl threshold at p3 = 1
    span_lo: float = 0.5  # -, reactivity span at p2 (p4) = 0: the valves' proportional band
    span_hi: float = 1.0  # -, reactivity span at p2 (p4) = 1
    force_filter: float = 0.2  # s, low-pass time constant of the sensed dig force
    # run
    dt: float = 0.02  # s, integration step
    t_max: float = 25.0  # s, digging time limit
    crowd_max: float = 6.0  # m, deepest the edge goes past the dig point (auto-dig holds there)
    stall_tau: float = 2.0  # s, stall supervisor time constant
    stall_end: float = 0.7  # -, supervisor level ending the dig (≈ 1.2 s of full stall)
    motion_ref: float = 0.25  # -, v/v_dig + lift/max + curl/max below which it counts as held
    apron_back: float = 0.8  # m, spill lands on the floor up to this far before the dig point
    relax_margin: float = 2.0  # m around the cut that the settling may change
    n_gamma: float = field(init=False)  # FEE factor at the optimal failure angle
    beta_deg: float = field(init=False)  # failure-plane angle, deg

    def __post_init__(self) -> None:
        n, b = earthmoving_n_gamma(self.rake_deg, self.phi_deg, self.delta_deg)
        object.__setattr__(self, "n_gamma", n)
        object.__setattr__(self, "beta_deg", b)

    @property
    def f_ref(self) -> float:
        """N: the controller's force scale, the most traction the firm floor gives a
        machine with a heaped bucket (so the sensed force never exceeds it)."""
        return self.traction_firm * (self.mass + self.capacity * self.density) * mc.G

    def kernel(self) -> Kernel:
        """The constants :func:`models.digging.dig` integrates with."""
        phi, delta = math.radians(self.phi_deg), math.radians(self.delta_deg)
        alpha = math.radians(self.rake_deg)
        # Failure planes from the flat-ground optimum up to near the steepest the wedge
        # geometry allows (cos(α+δ) + sin(α+δ) cot(β+φ) > 0).
        beta_top = math.pi / 2 - phi + math.atan(1.0 / math.tan(alpha + delta) if
                                                  alpha + delta != math.pi / 2 else 0.0)
        betas = np.linspace(math.radians(self.beta_deg), math.radians(self.beta_deg) +
                            0.9 * (beta_top - math.radians(self.beta_deg)), 8)
        den = math.cos(alpha + delta) + math.sin(alpha + delta) / np.tan(betas + phi)
        n_g = (1.0 / math.tan(alpha) + 1.0 / np.tan(betas)) / (2.0 * den)
        return Kernel(
            beta_cot=tuple(float(v) for v in 1.0 / np.tan(betas)),
            beta_ng=tuple(float(v) for v in n_g),
            g=mc.G, rho=self.density, n_gamma=self.n_gamma, n_q=2.0 * self.n_gamma,
            cot_beta=1.0 / math.tan(math.radians(self.beta_deg)), crescent=self.crescent,
            wall=(1.0 - math.sin(phi)) * math.tan(delta),
            c_fill=math.tan(delta), floor_drag=math.tan(delta) * self.bucket_mass * mc.G,
            c_front=math.tan(phi), lane=_LANE,
            n_flank=_N_FLANK, radius=self.radius, a0=math.radians(self.edge_angle0_deg),
            mouth=self.mouth, curl_max=math.radians(self.curl_max_deg),
            lift_rate=self.lift_rate, raise_rate=self.raise_rate, curl_rate=self.curl_rate,
            tau_force=self.force_filter, mass=self.mass,
            bucket_mass=self.bucket_mass, load_arm=self.load_arm, mu_firm=self.traction_firm,
            mu_loose=self.traction_loose, rr_firm=self.rolling, rr_loose=self.rolling_loose,
            h_loose=self.loose_depth, climb_share=self.climb_share, axle_back=self.axle_back,
            tyre_v=self.tyre_track / 2, tyre_half=self.tyre_width / 2,
            wall_len=self.wall_length, power=self.engine_power, v_couple=self.v_couple,
            stall_ratio=self.stall_ratio, coupling=self.coupling, gear_eff=self.gear_eff,
            eta_hyd=self.hydraulic_eff, throttle_rate=self.throttle_rate, v_dig=self.v_dig,
            cap_dig=self.capacity_dig, cap_heap=self.capacity,
            stall_tau=self.stall_tau, stall_end=self.stall_end, motion_ref=self.motion_ref,
            dt=self.dt, t_max=self.t_max, crowd_max=self.crowd_max, clearance=self.clearance,
            smooth_k=20.0,
        )

    def as_dict(self) -> dict:
        return asdict(self)


_N_FLANK = 3  # lanes sampled beside each side plate (0.3 m of flank)
DEFAULT_PARAMS = SimParams()
_KERNELS: dict[SimParams, Kernel] = {}


@dataclass(frozen=True)
class LoadingResult:
    """Outcome of one loading (SPEC §3)."""

    heightfield: Heightfield  # H' after the loading, the spill and the settling
    mass: float  # kg in the bucket, M
    time: float  # s, T: edge at the toe to bucket clear of the pile
    work: float  # J, W: engine work for traction (through the driveline) and hydraulics
    volume: float  # m³ in the bucket
    spilled: float  # m³ taken in but not retained: the apron and the heap left at the lip
    volume_before: float  # m³ of soil on the map before
    volume_after: float  # m³ after
    event: str = "curl"  # what ended the dig: "curl" (carry attitude), "stall", "time"
    trace: dict | None = None  # per-step time series (models.digging.TRACE) when asked for

    @property
    def balance(self) -> float:
        """Volume error before − after − bucket, m³ (≈ 0: soil is conserved)."""
        return self.volume_before - self.volume_after - self.volume


def controller(a_load, params: SimParams = DEFAULT_PARAMS) -> np.ndarray:
    """The admittance controller's setting for a_load [4]: [lift threshold, lift span,
    curl threshold, curl span] in N.

    Each component maps linearly onto its bounded range (fractions of F_ref):
    p1 → lift threshold [lift_lo, 1] (p1 = 1: the sensed force never gets there),
    p2 → lift span [span_lo, span_hi], p3 → curl threshold [curl_lo, curl_hi],
    p4 → curl span [span_lo, span_hi].
    """
    a, p = check_action(a_load), params
    f = p.f_ref
    return np.array([
        (p.lift_lo + (1.0 - p.lift_lo) * a[0]) * f,
        (p.span_lo + (p.span_hi - p.span_lo) * a[1]) * f,
        (p.curl_lo + (p.curl_hi - p.curl_lo) * a[2]) * f,
        (p.span_lo + (p.span_hi - p.span_lo) * a[3]) * f,
    ])


def check_action(a_load) -> np.ndarray:
    """a_load as a float64 [4] array in [0, 1]^4, or an InputError naming the problem."""
    try:
        a = np.asarray(a_load, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"a_load must be 4 numbers, got {a_load!r}") from None
    if a.shape != (4,):
        raise InputError(f"a_load must have 4 values, got {a.size}")
    if not np.isfinite(a).all() or (a < 0).any() or (a > 1).any():
        raise InputError(f"a_load values must be finite and in [0, 1], got {a.tolist()}")
    return a


@dataclass(frozen=True)
class _Frame:
    """The bucket frame at a dig pose: surface samples and the global cells in the path."""

    surface: np.ndarray  # [n_u, n_lanes] m, heights at u = -_U_BACK + i _DU, lanes across
    iy: np.ndarray  # [K] int, global rows of the cells under the bucket, ascending in u
    ix: np.ndarray  # [K] int, their columns
    u: np.ndarray  # [K] m, cell centres along the heading from the dig point
    half: float  # m, half a cell's extent along the heading
    cell_area: float  # m²


def _frame(hf: Heightfield, pose, p: SimParams) -> _Frame:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    half_w = p.width / 2
    back, ahead = 0.3, _U_AHEAD
    corners = np.array([[u, v] for u in (-back, ahead) for v in (-half_w, half_w)])
    ix0, ix1, iy0, iy1 = _index_box(hf, x + corners[:, 0] * c - corners[:, 1] * s,
                                    y + corners[:, 0] * s + corners[:, 1] * c, 0.0)
    gy, gx = np.mgrid[iy0:iy1, ix0:ix1]
    dx = hf.origin[0] + gx * hf.cell - x
    dy = hf.origin[1] + gy * hf.cell - y
    u, v = dx * c + dy * s, -dx * s + dy * c
    keep = (u >= -back) & (u <= ahead) & (np.abs(v) <= half_w)
    order = np.argsort(u[keep], kind="stable")
    # Lane × bin samples of the surface (bilinear, OpenCV): bucket lanes plus flank lanes.
    n_lanes = int(round(p.width / _LANE)) + 2 * _N_FLANK
    n_u = int(round((_U_BACK + _U_AHEAD) / _DU)) + 1
    u0, v0 = -_U_BACK, -(n_lanes * _LANE) / 2 + _LANE / 2
    m = np.array([
        [-s * _LANE, c * _DU, (x + u0 * c - v0 * s - hf.origin[0])],
        [c * _LANE, s * _DU, (y + u0 * s + v0 * c - hf.origin[1])],
    ]) / hf.cell
    surface = cv2.warpAffine(
        hf.z, m, (n_lanes, n_u), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0,
    ).astype(np.float64)
    half = 0.5 * hf.cell * (abs(c) + abs(s))
    return _Frame(surface, gy[keep][order], gx[keep][order], u[keep][order], half, hf.cell**2)


def _index_box(hf: Heightfield, wx, wy, margin: float) -> tuple[int, int, int, int]:
    ny, nx = hf.shape
    ix0 = int(math.floor((min(wx) - margin - hf.origin[0]) / hf.cell))
    ix1 = int(math.ceil((max(wx) + margin - hf.origin[0]) / hf.cell)) + 1
    iy0 = int(math.floor((min(wy) - margin - hf.origin[1]) / hf.cell))
    iy1 = int(math.ceil((max(wy) + margin - hf.origin[1]) / hf.cell)) + 1
    return max(ix0, 0), min(ix1, nx), max(iy0, 0), min(iy1, ny)


def simulate(
    hf: Heightfield, pose, a_load, *, params: SimParams = DEFAULT_PARAMS, trace: bool = False
) -> LoadingResult:
    """One loading at dig pose (x m, y m, θ rad) with controller parameters a_load ∈ [0,1]^4.

    ``a_load = [p1, p2, p3, p4]``: boom-lift threshold and reactivity span, bucket-
    curl threshold and span, as fractions of the controller's force scale (the
    firm-floor traction limit). Lift rate ∝ clip((F − p1 F_ref)/((p2 + s₀) F_ref),
    0, 1), curl likewise with p3, p4, so [1, 0, 0.5, 0.5] thrusts deep with no lift
    (the sensed force never exceeds the traction) and curls once the force passes
    half of F_ref. Deterministic; returns the new heightfield and M, T, W.
    """
    p = params
    a = check_action(a_load)
    # Any pose on the map will do: cut, apron and settling are clipped to the map, and the
    # world beyond it holds no soil, so nothing is lost at the border.
    pose = check_pose(hf, pose)
    fr = _frame(hf, pose, p)
    k = _KERNELS.get(p)
    if k is None:
        k = _KERNELS.setdefault(p, p.kernel())
    z = hf.z.astype(np.float64)  # working copy; float64 keeps the volume books exact
    rows = np.zeros((int(p.t_max / p.dt) + 2 if trace else 0, len(TRACE)))
    removed, out = dig(fr.surface, -_U_BACK, _DU, fr.u, z[fr.iy, fr.ix], fr.half,
                       fr.cell_area, controller(a, p), k, rows)
    z[fr.iy, fr.ix] -= removed
    t, w, v_b, v_front, v_side, _, s_max = (float(v) for v in out[:7])
    # Spill: what ran off the heap's sides lands along the path, from the floor in front
    # of the face into the cut (the apron); the heap pushed ahead of the lip falls back
    # onto the cut floor behind it as the bucket withdraws.
    half = p.width / 2 + 0.4
    _deposit(z, hf, pose, v_side, -p.apron_back, max(s_max, 0.3), half)
    _deposit(z, hf, pose, v_front, max(s_max - 0.8, 0.0), max(s_max, 0.3), p.width / 2)
    _settle(z, hf, pose, s_max, p)
    spill = v_front + v_side
    new = hf.with_z(np.maximum(z, 0.0).astype(np.float32))
    return LoadingResult(
        heightfield=new, mass=v_b * p.density, time=t, work=w, volume=v_b, spilled=spill,
        volume_before=hf.volume(), volume_after=new.volume(),
        event=("curl", "stall", "time")[int(out[10])],
        trace={name: rows[: int(out[11]), i].copy() for i, name in enumerate(TRACE)}
        if trace else None,
    )


def _deposit(z: np.ndarray, hf: Heightfield, pose, volume: float, lo: float, hi: float,
             half_w: float) -> None:
    """Spread ``volume`` m³ over u ∈ [lo, hi], |v| ≤ half_w of the bucket frame, in place.

    A raised-cosine layer in both directions, so the deposit has no edges for the
    settling to chew on; off the map it falls back to the nearest cell of the pose.
    """
    if volume <= 0.0:
        return
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    corners = np.array([[u, v] for u in (lo, hi) for v in (-half_w, half_w)])
    ix0, ix1, iy0, iy1 = _index_box(hf, x + corners[:, 0] * c - corners[:, 1] * s,
                                    y + corners[:, 0] * s + corners[:, 1] * c, 0.0)
    gy, gx = np.mgrid[iy0:max(iy1, iy0), ix0:max(ix1, ix0)]
    dx = hf.origin[0] + gx * hf.cell - x
    dy = hf.origin[1] + gy * hf.cell - y
    u, v = dx * c + dy * s, -dx * s + dy * c
    wu = np.clip((u - lo) / (hi - lo), 0.0, 1.0)
    wv = np.clip(np.abs(v) / half_w, 0.0, 1.0)
    weight = np.sin(np.pi * wu) ** 2 * np.cos(0.5 * np.pi * wv) ** 2
    total = float(weight.sum())
    if total <= 0.0:
        iy, ix = _nearest_cell(hf, x, y)
        z[iy, ix] += volume / hf.cell**2
        return
    z[iy0:iy1, ix0:ix1] += weight * (volume / (total * hf.cell**2))


def _nearest_cell(hf: Heightfield, x: float, y: float) -> tuple[int, int]:
    ny, nx = hf.shape
    ix = min(max(int(round((x - hf.origin[0]) / hf.cell)), 0), nx - 1)
    iy = min(max(int(round((y - hf.origin[1]) / hf.cell)), 0), ny - 1)
    return iy, ix


def _settle(z: np.ndarray, hf: Heightfield, pose, reach: float, p: SimParams) -> None:
    """Settle the disturbed area in place (granular hysteresis, models.repose.settle).

    The soil the loading moved (the cut, the spill) and whatever an avalanche from it
    reaches comes to rest at the dynamic angle; soil at rest holds up to the static
    angle of repose. So dug faces end no steeper than a fresh one, and the settling
    stays where the loading disturbed the pile. The box is the cut, the apron and a
    margin the avalanches may reach.
    """
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    half = p.width / 2 + 0.4
    corners = np.array([[u, v] for u in (-p.apron_back, reach + 0.6) for v in (-half, half)])
    ix0, ix1, iy0, iy1 = _index_box(hf, x + corners[:, 0] * c - corners[:, 1] * s,
                                    y + corners[:, 0] * s + corners[:, 1] * c, p.relax_margin)
    sub = z[iy0:iy1, ix0:ix1]
    moved = sub != hf.z[iy0:iy1, ix0:ix1]
    out, _, _ = settle(sub, moved, cell=hf.cell, static_deg=p.repose_deg,
                       dynamic_deg=p.settle_deg)
    z[iy0:iy1, ix0:ix1] = out
