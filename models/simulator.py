"""Reference loading simulator: one automatic bucket filling in a gravel heightfield.

Stands in for the paper's DEM simulator (SPEC §3, §6); the equations, every
parameter and its source are in ``docs/simulator.md``. In one sentence: the
machine drives the bucket into the pile with tyre traction against a
cohesionless Fundamental-Earthmoving-Equation resistance, an admittance-type
controller lifts the boom and curls the bucket as the dig force rises, soil that
the cutting edge passes under enters the bucket up to its capacity, the excess
stays on the pile in front of the lip, and the disturbed area relaxes to the
angle of repose.

Soil bookkeeping is done on the global grid's own cells (no resampling), so
pile volume before = pile volume after + bucket volume to float rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from wlplan.models import machine as mc
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield, check_pose
from wlplan.models.repose import relax

# Part of every identity computed from the simulator's answers (datasets, world models,
# search keys, results), so nothing computed against another version is reused.
SIM_VERSION = "sim-1"

A_LOAD_INITIAL = (1.0, 0.0, 0.5, 0.5)  # paper §4.1.1: thrust deep, little or no lift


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
    fill_resistance: float = 1.2  # c_f: filling resistance c_f ρ g V per m³ in the bucket
    repose_deg: float = mc.REPOSE_ANGLE_DEG  # deg (SPEC §2)
    # machine
    mass: float = mc.MASS_VEHICLE  # kg
    traction_max: float = mc.TRACTION_MAX  # N, adhesion-limited tractive effort
    wheel_power: float = mc.WHEEL_POWER  # W at the wheels
    rolling: float = mc.ROLLING_COEFF  # μ_r
    throttle_rate: float = mc.THROTTLE_RATE  # 1/s
    v_dig: float = 1.0  # m/s (3.6 km/h) target speed into the pile, auto-dig entry speed
    # bucket and boom
    width: float = mc.BUCKET_WIDTH  # m
    capacity: float = mc.BUCKET_CAPACITY  # m³ heaped
    radius: float = mc.BUCKET_RADIUS  # m, pivot to cutting edge
    mouth: float = 0.9  # m, height of the bucket opening above the cutting edge
    edge_angle0_deg: float = -30.0  # deg, edge below the pivot at the start (floor level)
    curl_max_deg: float = 90.0  # deg of curl from digging to carry position
    bucket_mass: float = mc.BUCKET_ASSEMBLY_MASS  # kg lifted with the load
    lift_rate: float = 0.30  # m/s, max boom-pivot rise speed while digging
    tilt_rate: float = 0.20  # rad/s, max curl rate while digging
    clearance: float = 0.15  # m the edge rises above the soil at breakout
    # controller: rates ∝ clip((F - p_thr F_max) / (p_span F_max + span_min), 0, 1)
    span_min: float = 0.02  # fraction of F_max, keeps a zero span a steep ramp, not a 0/0
    # run
    reach: float = 2.2  # m, max edge travel into the pile (front wheels reach the toe)
    dt: float = 0.05  # s, integration step
    t_max: float = 25.0  # s, digging time limit
    t_stall: float = 1.5  # s at standstill with no boom/bucket motion ends the dig
    relax_margin: float = 2.0  # m around the cut that the repose relaxation may change
    n_gamma: float = field(init=False)  # FEE factor at the optimal failure angle
    beta_deg: float = field(init=False)  # failure-plane angle, deg

    def __post_init__(self) -> None:
        n, b = earthmoving_n_gamma(self.rake_deg, self.phi_deg, self.delta_deg)
        object.__setattr__(self, "n_gamma", n)
        object.__setattr__(self, "beta_deg", b)


DEFAULT_PARAMS = SimParams()


@dataclass(frozen=True)
class LoadingResult:
    """Outcome of one loading (SPEC §3)."""

    heightfield: Heightfield  # H' after the loading and relaxation
    mass: float  # kg in the bucket, M
    time: float  # s, T: contact to bucket clear of the pile
    work: float  # J, W: positive mechanical work (traction + hydraulics)
    volume: float  # m³ in the bucket
    spilled: float  # m³ that reached the lip but stayed on the pile
    volume_before: float  # m³ of soil on the map before
    volume_after: float  # m³ after
    trace: dict | None = None  # per-step time series when asked for

    @property
    def balance(self) -> float:
        """Volume error before − after − bucket, m³ (≈ 0: soil is conserved)."""
        return self.volume_before - self.volume_after - self.volume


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


@dataclass
class _Strip:
    """The global cells under the bucket's path, sorted by distance along the heading."""

    iy: np.ndarray  # [K] int, global row
    ix: np.ndarray  # [K] int, global column
    u: np.ndarray  # [K] m along the heading from the dig point, ascending
    ahead: np.ndarray  # [n_bins, n_lanes] m, surface sampled in 0.1 m bins × lanes
    back: float  # m of strip behind the dig point
    cell_area: float  # m² of one global cell


def _strip(hf: Heightfield, pose, p: SimParams) -> _Strip:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    back, length, half = 0.3, p.reach + p.radius, p.width / 2
    # Global cells whose centre lies in the bucket's swept rectangle.
    corners = np.array([[u, v] for u in (-back, length) for v in (-half, half)])
    wx = x + corners[:, 0] * c - corners[:, 1] * s
    wy = y + corners[:, 0] * s + corners[:, 1] * c
    ix0, ix1, iy0, iy1 = _index_box(hf, wx, wy, 0.0)
    gy, gx = np.mgrid[iy0:iy1, ix0:ix1]
    dx = hf.origin[0] + gx * hf.cell - x
    dy = hf.origin[1] + gy * hf.cell - y
    u, v = dx * c + dy * s, -dx * s + dy * c
    keep = (u >= -back) & (u <= length) & (np.abs(v) <= half)
    order = np.argsort(u[keep], kind="stable")
    # Lane × bin samples of the surface for the force model only (bilinear, OpenCV).
    n_bins, n_lanes = int(round((back + length) / 0.1)), int(round(p.width / 0.1))
    u0, v0 = -back + 0.05, -half + 0.05
    m = np.array(
        [
            [-s, c, (x + u0 * c - v0 * s - hf.origin[0]) / hf.cell],
            [c, s, (y + u0 * s + v0 * c - hf.origin[1]) / hf.cell],
        ]
    ) * np.array([[0.1 / hf.cell] * 2 + [1.0]] * 2)
    ahead = cv2.warpAffine(
        hf.z, m, (n_lanes, n_bins), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0,
    ).astype(np.float64)
    return _Strip(gy[keep][order], gx[keep][order], u[keep][order], ahead, back, hf.cell**2)


def _index_box(hf: Heightfield, wx, wy, margin: float) -> tuple[int, int, int, int]:
    ny, nx = hf.shape
    ix0 = int(math.floor((min(wx) - margin - hf.origin[0]) / hf.cell))
    ix1 = int(math.ceil((max(wx) + margin - hf.origin[0]) / hf.cell)) + 1
    iy0 = int(math.floor((min(wy) - margin - hf.origin[1]) / hf.cell))
    iy1 = int(math.ceil((max(wy) + margin - hf.origin[1]) / hf.cell)) + 1
    return max(ix0, 0), min(ix1, nx), max(iy0, 0), min(iy1, ny)


def _dig_force(row: np.ndarray, z_edge: float, p: SimParams) -> float:
    """FEE resistance [N] of the soil face ahead of the edge, lane by lane (SPEC §6).

    ``F = γ g N_γ (Σ_lanes Δw d² + κ cot β (d_left³ + d_right³) / 2)``: the
    Godwin–Spoor crescents add width κ d cot β at each side of the bucket.
    """
    d = np.maximum(row - z_edge, 0.0)
    cot_b = 1.0 / math.tan(math.radians(p.beta_deg))
    body = 0.1 * float(np.dot(d, d))
    sides = p.crescent * cot_b * 0.5 * (d[0] ** 3 + d[-1] ** 3)
    return p.density * mc.G * p.n_gamma * (body + sides)


def simulate(
    hf: Heightfield, pose, a_load, *, params: SimParams = DEFAULT_PARAMS, trace: bool = False
) -> LoadingResult:
    """One loading at dig pose (x m, y m, θ rad) with controller parameters a_load ∈ [0,1]^4.

    ``a_load = [p1, p2, p3, p4]``: boom-lift threshold and reactivity span, bucket-
    tilt threshold and span, as fractions of the machine's max dig force. Lift rate
    ∝ clip((F − p1·F_max)/(p2·F_max), 0, 1), tilt rate likewise with p3, p4, so
    [1, 0, 0.5, 0.5] thrusts deep with no lift and curls once the force passes half
    of F_max. Deterministic; returns the new heightfield and M, T, W.
    """
    p = params
    a = check_action(a_load)
    # Any pose on the map will do: cut and relaxation are clipped to the map, and the
    # world beyond it holds no soil, so nothing is lost at the border.
    pose = check_pose(hf, pose)
    strip = _strip(hf, pose, p)
    z = hf.z.astype(np.float64)  # working copy; float64 keeps the volume books exact
    st = _dig(z, strip, a, p, trace)
    _settle(z, hf, pose, st, p)
    new = hf.with_z(z.astype(np.float32))
    vol_after = new.volume()
    vol_before = hf.volume()
    # Casting the relaxed field to float32 moves ~1e-8 m³; book it against the bucket
    # would hide bugs, so the balance is reported as computed.
    return LoadingResult(
        heightfield=new,
        mass=st["volume"] * p.density,
        time=st["time"],
        work=st["work"],
        volume=st["volume"],
        spilled=st["spilled"],
        volume_before=vol_before,
        volume_after=vol_after,
        trace=st.get("trace"),
    )


def _dig(z: np.ndarray, strip: _Strip, a: np.ndarray, p: SimParams, want_trace: bool) -> dict:
    """Integrate the digging and breakout; removes soil from ``z`` in place."""
    cell_area = strip.cell_area
    f_max = p.traction_max
    lift_thr, lift_span = a[0] * f_max, a[1] * f_max + p.span_min * f_max
    tilt_thr, tilt_span = a[2] * f_max, a[3] * f_max + p.span_min * f_max
    a0 = math.radians(p.edge_angle0_deg)
    curl_max = math.radians(p.curl_max_deg)
    m_tot = p.mass
    sp = -p.radius * math.cos(a0)  # pivot along-track so that the edge starts at u = 0
    zp = -p.radius * math.sin(a0)  # pivot height so that the edge starts on the ground
    v = thr = phi = t = work = vol = spilled = 0.0
    passed = 0  # strip cells [0, passed) are behind the edge
    s_edge_max = 0.0
    still = 0.0
    tr = {k: [] for k in ("t", "s", "z", "v", "F", "phi", "V")} if want_trace else None
    n_bins = strip.ahead.shape[0]
    while True:
        ang = a0 + phi
        se, ze = sp + p.radius * math.cos(ang), zp + p.radius * math.sin(ang)
        # The face is the first bin of surface samples the edge has not yet passed.
        k = min(int(math.floor((s_edge_max + strip.back - 0.05) / 0.1)) + 1, n_bins - 1)
        # Face resistance plus the filling resistance of the soil already in the bucket,
        # which the incoming soil must push up and back (Zelenin/Hemami-type term).
        force = _dig_force(strip.ahead[k], ze, p) + p.fill_resistance * p.density * mc.G * vol
        f_meas = min(force, f_max)
        lift = p.lift_rate * min(max((f_meas - lift_thr) / lift_span, 0.0), 1.0)
        tilt = p.tilt_rate * min(max((f_meas - tilt_thr) / tilt_span, 0.0), 1.0)
        # Traction: full throttle up to the entry speed, adhesion- and power-limited.
        thr = min(1.0, thr + p.throttle_rate * p.dt)
        f_trac = thr * min(p.traction_max, p.wheel_power / max(v, 0.1))
        roll = p.rolling * m_tot * mc.G
        acc = (f_trac - force - roll) / m_tot
        if v + acc * p.dt > p.v_dig:  # hold the entry speed rather than accelerate past it
            f_trac = max(0.0, force + roll + m_tot * (p.v_dig - v) / p.dt)
            acc = (p.v_dig - v) / p.dt
        v_new = max(0.0, v + acc * p.dt)
        if v_new == 0.0:
            f_trac = min(f_trac, force + roll)  # static: the pile holds the machine
        # Positive mechanical work: traction, boom lift (bucket + load) and cutting by the
        # hydraulics (edge motion relative to the machine against the dig force).
        d_lift, d_phi = lift * p.dt, tilt * p.dt
        m_lift = p.bucket_mass + vol * p.density
        dse_rel = p.radius * (math.cos(ang + d_phi) - math.cos(ang))
        dze = d_lift + p.radius * (math.sin(ang + d_phi) - math.sin(ang))
        work += f_trac * 0.5 * (v + v_new) * p.dt
        work += m_lift * mc.G * d_lift + vol * p.density * mc.G * max(dze - d_lift, 0.0)
        if force > 0:
            work += force * math.hypot(dse_rel, dze)
        sp += 0.5 * (v + v_new) * p.dt
        zp += d_lift
        phi = min(curl_max, phi + d_phi)
        v = v_new
        t += p.dt
        # Soil the edge has passed under enters the bucket (cut at the edge height).
        ang = a0 + phi
        se, ze = sp + p.radius * math.cos(ang), zp + p.radius * math.sin(ang)
        s_edge_max = max(s_edge_max, se)
        end = int(np.searchsorted(strip.u, s_edge_max, side="right"))
        if end > passed:
            iy, ix = strip.iy[passed:end], strip.ix[passed:end]
            h = z[iy, ix]
            # Only the slab between the edge and the top of the bucket's mouth enters;
            # the overburden above it rides on the bucket and drops back into the cut.
            cut = np.clip(h - ze, 0.0, p.mouth)
            z[iy, ix] = h - cut
            vol += float(cut.sum()) * cell_area
            passed = end
        if vol > p.capacity:
            spilled += _spill(z, strip, passed, s_edge_max, vol - p.capacity, cell_area)
            vol = p.capacity
        if tr is not None:
            for key, val in zip(tr, (t, se, ze, v, force, phi, vol), strict=True):
                tr[key].append(val)
        still = still + p.dt if (v == 0.0 and lift == 0.0 and tilt == 0.0) else 0.0
        done = (
            vol >= p.capacity * (1 - 1e-9)
            or phi >= curl_max
            or s_edge_max >= p.reach
            or t >= p.t_max
            or still >= p.t_stall
        )
        if done:
            break
    t_b, w_b, z_top = _breakout(z, strip, passed, s_edge_max, zp, ze, phi, vol, p)
    out = {"time": t + t_b, "work": work + w_b, "volume": vol, "spilled": spilled}
    out.update(s_edge=s_edge_max, z_edge=ze, z_clear=z_top, t_dig=t)
    if tr is not None:
        out["trace"] = {k: np.asarray(val) for k, val in tr.items()}
    return out


def _spill(z, strip: _Strip, passed: int, s_edge: float, excess: float, cell_area: float) -> float:
    """Leave ``excess`` m³ on the pile just in front of the lip; returns what was left."""
    lo = passed
    hi = int(np.searchsorted(strip.u, s_edge + 0.3, side="right"))
    if hi <= lo:  # the lip is at the end of the strip: heap onto the last cells passed
        lo = max(0, passed - 26)
        hi = passed
    iy, ix = strip.iy[lo:hi], strip.ix[lo:hi]
    np.add.at(z, (iy, ix), excess / (len(iy) * cell_area))
    k = np.floor((strip.u[lo:hi] + strip.back) / 0.1).astype(int)
    for kk in np.unique(k):
        if 0 <= kk < strip.ahead.shape[0]:
            strip.ahead[kk] += excess / (len(iy) * cell_area)
    return excess


def _breakout(z, strip: _Strip, passed: int, s_edge: float, zp, ze, phi, vol, p: SimParams):
    """Curl to the carry position and lift the edge clear of the soil: (time s, work J, z m)."""
    lo = int(np.searchsorted(strip.u, s_edge - 0.5))
    hi = int(np.searchsorted(strip.u, s_edge + 0.3, side="right"))
    local = z[strip.iy[lo:hi], strip.ix[lo:hi]]
    z_top = (float(local.max()) if local.size else 0.0) + p.clearance
    rise = max(0.0, z_top - ze)
    curl_left = math.radians(p.curl_max_deg) - phi
    t = max(rise / p.lift_rate, curl_left / p.tilt_rate)
    a0 = math.radians(p.edge_angle0_deg)
    curl_rise = p.radius * (math.sin(a0 + math.radians(p.curl_max_deg)) - math.sin(a0 + phi))
    m_load = vol * p.density
    w = (p.bucket_mass + m_load) * mc.G * rise + m_load * mc.G * max(curl_rise, 0.0)
    return t, w, z_top


def _settle(z: np.ndarray, hf: Heightfield, pose, st: dict, p: SimParams) -> None:
    """Relax the disturbed area (the cut plus a margin) to the angle of repose, in place."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    half = p.width / 2
    us = (-0.3, st["s_edge"] + 0.3)
    corners = np.array([[u, v] for u in us for v in (-half, half)])
    wx = x + corners[:, 0] * c - corners[:, 1] * s
    wy = y + corners[:, 0] * s + corners[:, 1] * c
    ix0, ix1, iy0, iy1 = _index_box(hf, wx, wy, p.relax_margin)
    sub, _ = relax(z[iy0:iy1, ix0:ix1], cell=hf.cell, angle_deg=p.repose_deg)
    z[iy0:iy1, ix0:ix1] = sub
    st["relaxed_box"] = (iy0, iy1, ix0, ix1)
