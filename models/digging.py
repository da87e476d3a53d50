"""The bucket-filling dynamics of the reference simulator, as one compiled loop.

One call integrates a loading from the moment the cutting edge touches the
toe until the bucket is clear of the pile: tyre traction against the soil's
resistance, an admittance controller that lifts and curls as the measured dig
force rises, hydraulics limited by the engine power the driveline leaves,
continuous intake of the soil the edge passes, and the bucket's retention.
Everything is in the bucket frame (u along the dig heading from the dig
point, v across it, z up); :mod:`models.simulator` builds that frame from the
heightfield and writes the cut back. The equations and every constant are in
docs/simulator.md.

The loop is explicit (forces and rates from the state at the start of each
step), so a step shortened to the instant an end condition is met is the exact
linear interpolation of that step: events are located within the step, which
keeps M, T and W continuous in the controller's parameters.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from wlplan.models.driveline import engine_power, max_force
from wlplan.models.jit import jit

# Trace columns (one row per step; see Kernel.trace): the loading's time series.
TRACE = ("t", "s_edge", "z_edge", "v", "force", "traction", "lift", "curl", "phi", "volume",
         "p_trac", "p_hyd", "traction_limit")


class Kernel(NamedTuple):
    """Every constant of the integration, SI units (built by models.simulator.SimParams)."""

    g: float  # m/s²
    rho: float  # kg/m³, bulk density
    n_gamma: float  # FEE weight factor N_γ at the critical failure angle
    n_q: float  # FEE surcharge factor N_q (= 2 N_γ, Reece)
    cot_beta: float  # cot of the failure-plane angle β on flat ground
    beta_cot: tuple  # cot β of the candidate failure planes (flat-ground β up to 70°)
    beta_ng: tuple  # N_γ at each of them (N_q = 2 N_γ)
    crescent: float  # Godwin–Spoor crescent factor κ
    wall: float  # K₀ tan δ: side-plate friction per unit lateral earth pressure
    c_fill: float  # floor drag of the load per unit load weight (tan δ)
    floor_drag: float  # N, floor drag of the empty bucket (tan δ × its weight on the floor)
    c_front: float  # resistance of the heap pushed ahead of the lip per unit weight (tan φ)
    lane: float  # m, lane width
    n_flank: int  # flank lanes each side (outside the bucket)
    radius: float  # m, pivot to cutting edge
    a0: float  # rad, edge angle below the pivot at the start
    mouth: float  # m, deepest slab the opening takes per pass
    curl_max: float  # rad, curl from dig to carry
    lift_rate: float  # m/s, most boom lift the controller commands while digging
    raise_rate: float  # m/s, boom raise speed at breakout (loaded, full flow)
    curl_rate: float  # rad/s, pump-flow limit of the curl
    tau_force: float  # s, low-pass of the measured dig force
    mass: float  # kg, machine
    bucket_mass: float  # kg lifted by the boom besides the load
    load_arm: float  # m, curl arm of the load's centre of mass relative to R
    mu_firm: float  # -, traction coefficient on the firm floor
    mu_loose: float  # -, on loose spoil
    rr_firm: float  # -, rolling resistance on the firm floor
    rr_loose: float  # -, on loose spoil
    h_loose: float  # m of loose soil under the tyres for full loose-soil behaviour
    climb_share: float  # -, share of the weight lifted when the front tyres climb
    axle_back: float  # m, front axle behind the boom pivot
    tyre_v: float  # m, half track of the tyres
    tyre_half: float  # m, half width of a tyre
    wall_len: float  # m, side-plate length behind the edge
    power: float  # W, engine power
    v_couple: float  # m/s, converter speed ratio 1 in the digging gear
    stall_ratio: float  # -, converter stall torque ratio
    coupling: float  # -, converter coupling point
    gear_eff: float  # -, gearbox efficiency
    eta_hyd: float  # -, hydraulic efficiency (pump to cylinder)
    throttle_rate: float  # 1/s
    v_dig: float  # m/s, entry speed held until the pile slows the machine
    cap_dig: float  # m³ the bucket retains at the digging attitude
    cap_heap: float  # m³ heaped capacity, retained at the carry attitude
    stall_tau: float  # s, time constant of the stall supervisor
    stall_end: float  # -, supervisor level that ends the dig
    motion_ref: float  # -, normalised motion (speed + lift + curl) below which it is held
    dt: float  # s, integration step
    t_max: float  # s, digging time limit
    crowd_max: float  # m, deepest the edge may go into the pile (the auto-dig's limit)
    clearance: float  # m the edge rises above the soil ahead at breakout
    smooth_k: float  # 1/m, sharpness of the smooth maximum of the breakout clearance


@jit
def _interp(s, u0, du, u, j):
    """Surface sample of lane j at u [m], linear along u (clamped at the ends)."""
    x = (u - u0) / du
    n = s.shape[0]
    if x <= 0.0:
        return s[0, j]
    if x >= n - 1:
        return s[n - 1, j]
    i = int(x)
    f = x - i
    return s[i, j] * (1.0 - f) + s[i + 1, j] * f


@jit
def _smoothstep(x):
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * (3.0 - 2.0 * x)


@jit
def _interp1(z, u0, du, u):
    """Linear interpolation of a 1-D profile z sampled at u0 + i du (clamped)."""
    x = (u - u0) / du
    n = z.shape[0]
    if x <= 0.0:
        return z[0]
    if x >= n - 1:
        return z[n - 1]
    i = int(x)
    f = x - i
    return z[i] * (1.0 - f) + z[i + 1] * f


@jit
def _cut_surface(s, zpass, u0, du, u, j, mouth, s_max):
    """Soil height of bucket lane j at u, the cut floor where the edge has passed, m."""
    h = _interp(s, u0, du, u, j)
    if u < 0.0 or u > s_max:  # the edge starts at the dig point, u = 0
        return h
    return h - min(max(h - _interp1(zpass, u0, du, u), 0.0), mouth)


@jit
def _resistance(s, u0, du, se, ze, k, cum):
    """Soil resistance on the bucket at edge (se, ze): face (FEE), crescents, side walls [N].

    Returns (face force, mean soil depth over the lanes m).
    """
    rg = k.rho * k.g
    nf = k.n_flank
    nb = s.shape[1] - 2 * nf
    face = 0.0
    dsum = 0.0
    for j in range(nf, nf + nb):
        d = max(_interp(s, u0, du, se, j) - ze, 0.0)
        dsum += d
        if d <= 0.0:
            continue
        # Surcharge: soil standing above the flat-ground wedge (z_e + d) over the wedge's
        # footprint, d cot β ahead of the edge (a rising face loads the wedge). The soil
        # fails on the plane that needs the least force: with a surcharge that is steeper
        # (shorter) than the flat-ground β, so β is chosen per lane from a grid.
        # The excess over the wedge top sampled once, 0.1 m apart out to the flat-ground
        # wedge (the longest), and its running integral read at each plane's footprint.
        top = ze + d
        n = min(int(d * k.beta_cot[0] / 0.1) + 2, cum.shape[0] - 1)
        cum[0] = 0.0
        e_prev = max(_interp(s, u0, du, se, j) - top, 0.0)
        for i in range(1, n + 1):
            e = max(_interp(s, u0, du, se + 0.1 * i, j) - top, 0.0)
            cum[i] = cum[i - 1] + 0.05 * (e_prev + e)
            e_prev = e
        best = 1e300
        for b in range(len(k.beta_cot)):
            reach = d * k.beta_cot[b]
            x = reach / 0.1
            i = min(int(x), n - 1)
            area = cum[i] + (cum[i + 1] - cum[i]) * (x - i)
            q = rg * area / reach
            f = rg * d * d * k.beta_ng[b] + q * d * 2.0 * k.beta_ng[b]
            if f < best:
                best = f
        face += best * k.lane
    # Godwin–Spoor crescents at both sides; flank soil standing above the crescent's top
    # (a slot's walls) loads it as a surcharge: McKyes' side wedges under confinement.
    for side in range(2):
        j_end = nf if side == 0 else nf + nb - 1
        d = max(_interp(s, u0, du, se, j_end) - ze, 0.0)
        if d <= 0.0:
            continue
        fl = 0.0
        for m in range(nf):
            jj = m if side == 0 else nf + nb + m
            fl += _interp(s, u0, du, se, jj)
        q_side = rg * max(fl / nf - ze - d, 0.0)
        face += (rg * k.n_gamma * d * d + k.n_q * q_side * d) * k.crescent * d * k.cot_beta / 2.0
    # Side plates sliding past standing flank soil behind the edge: at-rest earth pressure
    # (K₀, Jaky) times soil–steel friction, over the plate length.
    walls = 0.0
    for side in range(2):
        jj = nf - 1 if side == 0 else nf + nb
        for m in range(5):
            u = se - k.wall_len * (m + 0.5) / 5.0
            hf = max(_interp(s, u0, du, u, jj) - ze, 0.0)
            walls += 0.5 * rg * hf * hf * k.wall * k.wall_len / 5.0
    return face + walls, dsum / nb


@jit
def _tyres(s, zpass, u0, du, u_axle, s_max, k):
    """(soil depth under the front tyres m, slope of the ground they climb) at u_axle."""
    nf = k.n_flank
    nb = s.shape[1] - 2 * nf
    h = 0.0
    hb = 0.0
    n = 0
    for j in range(nf, nf + nb):
        v = (j - nf + 0.5) * k.lane - nb * k.lane / 2.0
        if abs(abs(v) - k.tyre_v) > k.tyre_half:
            continue
        h += _cut_surface(s, zpass, u0, du, u_axle + 0.2, j, k.mouth, s_max)
        hb += _cut_surface(s, zpass, u0, du, u_axle - 0.2, j, k.mouth, s_max)
        n += 1
    if n == 0:
        return 0.0, 0.0
    return 0.5 * (h + hb) / n, (h - hb) / n / 0.4


@jit
def _capacity(phi, k):
    """m³ the bucket retains at curl phi: from the digging attitude to heaped at carry."""
    return k.cap_dig + (k.cap_heap - k.cap_dig) * _smoothstep(phi / k.curl_max)


@jit
def dig(s, u0, du, cell_u, cell_h, cell_half, cell_area, ctrl, k, trace):
    """Integrate one loading; returns (removed [K] m, results [12]).

    s: [n_u, n_lanes] surface heights (m) at u = u0 + i du, lanes 0.1 m apart across
    the flank, bucket and flank bands. cell_u [K] (ascending), cell_h [K]: along-track
    position and height of every global cell under the bucket; cell_half: half their
    along-track extent; cell_area m². ctrl [4]: lift threshold, lift span, curl
    threshold, curl span [N] (models.simulator.controller). trace [R, len(TRACE)]: filled row
    by row while it has room (pass shape [0, n] for none). Results: time s, work J,
    bucket m³, front heap m³, side spill m³, intake m³, edge reach m, edge height m,
    dig time s, steps, end event (0 curl, 1 stall, 2 time limit), trace rows.
    """
    removed = np.zeros(cell_u.shape[0])
    cum = np.zeros(64)  # scratch for the surcharge integral (_resistance)
    heap_top = np.zeros(cell_u.shape[0])  # m of overburden above the opening, riding the bucket
    k_end = 0  # cells [0, k_end) have been reached by the edge
    zpass = np.zeros(s.shape[0])
    x_p = -k.radius * math.cos(k.a0)  # pivot behind the edge, edge on the ground at u = 0
    z_p = -k.radius * math.sin(k.a0)
    phi = v = thr = t = work = 0.0
    v_b = v_f = v_side = v_in = 0.0
    s_max = 0.0
    f_filt = 0.0
    stall = 0.0
    k_lo = 0
    steps = 0
    rows = 0
    event = 2
    held = False
    lift_thr, lift_span, curl_thr, curl_span = ctrl[0], ctrl[1], ctrl[2], ctrl[3]
    while True:
        ang = k.a0 + phi
        se = x_p + k.radius * math.cos(ang)
        ze = z_p + k.radius * math.sin(ang)
        face, _ = _resistance(s, u0, du, se, ze, k, cum)
        m_load = k.rho * v_b
        # The bucket's penetration resistance: its floor and its load dragged over the cut
        # floor, and the heap it pushes ahead of the lip.
        res = face + k.floor_drag + k.rho * k.g * (k.c_fill * v_b + k.c_front * v_f)
        # Tyres: traction and rolling resistance fall from firm floor to loose spoil; the
        # front tyres climbing soil lift part of the machine (a soft reach into the pile).
        h_t, slope = _tyres(s, zpass, u0, du, x_p - k.axle_back, s_max, k)
        loose = _smoothstep(h_t / k.h_loose)
        m_tot = k.mass + m_load
        f_adh = (k.mu_firm + (k.mu_loose - k.mu_firm) * loose) * m_tot * k.g
        roll = ((k.rr_firm + (k.rr_loose - k.rr_firm) * loose) * m_tot * k.g
                + k.climb_share * m_tot * k.g * max(slope, 0.0))
        # Controller: lift and curl rates from the sensed (filtered) dig force.
        c_lift = min(max((f_filt - lift_thr) / lift_span, 0.0), 1.0)
        c_curl = min(max((f_filt - curl_thr) / curl_span, 0.0), 1.0)
        if phi >= k.curl_max:
            c_curl = 0.0
        zdot = k.lift_rate * c_lift
        wdot = k.curl_rate * c_curl
        # Hydraulic power: against the soil along the edge's motion relative to the machine,
        # lifting bucket and load, and raising the load's centre by the curl. The pumps come
        # first: the engine lugs, and the converter gets what they leave (loaders push less
        # while they curl or lift).
        ex = -k.radius * math.sin(ang) * wdot
        ez = zdot + k.radius * math.cos(ang) * wdot
        p_req = (res * math.sqrt(ex * ex + ez * ez) + (k.bucket_mass + m_load) * k.g * zdot
                 + m_load * k.g * k.load_arm * k.radius * max(math.cos(ang), 0.0) * wdot)
        p_av = k.eta_hyd * k.power
        scale = 1.0 if p_req <= p_av else p_av / p_req
        zdot *= scale
        wdot *= scale
        p_hyd = p_req * scale  # W at the cylinders (the pumps draw p_hyd / eta_hyd)
        # Traction: full throttle up to the entry speed, limited by adhesion and by the
        # engine power the pumps leave, through the converter in first gear.
        thr = min(1.0, thr + k.throttle_rate * k.dt)
        f = thr * min(f_adh, max_force(v, max(k.power - p_hyd / k.eta_hyd, 0.0), k.v_couple,
                                       k.stall_ratio, k.coupling, k.gear_eff))
        acc = (f - res - roll) / m_tot
        if v + acc * k.dt > k.v_dig:  # hold the entry speed rather than accelerate past it
            f = max(0.0, res + roll + m_tot * (k.v_dig - v) / k.dt)
            acc = (k.v_dig - v) / k.dt
        if held:  # at the crowd limit the auto-dig stops pushing and holds the machine
            f = 0.0
            acc = 0.0
        p_trac = engine_power(f, v, k.v_couple, k.stall_ratio, k.coupling, k.gear_eff)
        moving = v + acc * k.dt > 0.0
        # The dig force the controller senses is what the soil takes: its resistance while
        # the bucket moves through it, the machine's push once the pile holds it. It acts
        # on the next step's rates through the sensor's low-pass.
        f_meas = res if moving else min(res, max(f - roll, 0.0))
        f_filt += (f_meas - f_filt) * min(k.dt / k.tau_force, 1.0)
        # Stall supervisor: a leaky integral of "nothing moves" that ends the dig.
        # Held: the machine no longer advances and the bucket barely moves. A curl that
        # frees a held machine counts as progress; a curl creeping along against a held
        # machine does not (the breakout finishes it faster).
        motion = v / k.v_dig + zdot / k.lift_rate + wdot / k.curl_rate
        still = max(1.0 - motion / k.motion_ref, 0.0)
        # Deep enough: over the last half metre before its crowd limit the supervisor
        # counts the dig as done as it would a held machine, so reaching the limit ends
        # it the way a stall does.
        still = max(still, _smoothstep((se - k.crowd_max + 0.5) / 0.5))
        d_stall = still - stall / k.stall_tau
        # End events within the step (curl complete, stall, time limit): the step is cut
        # short at the first of them.
        h = k.dt
        event = -1
        if wdot > 0.0 and phi + wdot * h >= k.curl_max:
            h = (k.curl_max - phi) / wdot
            event = 0
        if d_stall > 0.0 and stall + d_stall * h > k.stall_end:
            h = (k.stall_end - stall) / d_stall
            event = 1
        # The edge's speed along the pile (travel plus the curl's own swing of the edge).
        s_rate = v + acc * 0.5 * h - k.radius * math.sin(ang) * wdot
        reach_limit = False
        if not held and v > 0.0 and s_rate > 0.0 and se + s_rate * h >= k.crowd_max:
            h = max((k.crowd_max - se) / s_rate, 0.0)
            reach_limit = True
        if t + h >= k.t_max:
            h = k.t_max - t
            event = 2
        done = event >= 0
        v_new = max(v + acc * h, 0.0)
        # W: positive mechanical work on the soil, the load and the machine (tyres and
        # cylinders); the driveline's and the pumps' own losses are not part of it.
        work += (f * 0.5 * (v + v_new) + p_hyd) * h
        x_p += 0.5 * (v + v_new) * h
        z_p += zdot * h
        phi = min(phi + wdot * h, k.curl_max)
        v = v_new
        if reach_limit:  # from now on the machine is held at its crowd limit
            held = True
            v = 0.0
        stall += d_stall * h
        t += h
        steps += 1
        # Continuous intake: each global cell enters in proportion to the share of its
        # along-track extent the edge has newly passed, the slab between the edge and
        # the top of the opening.
        ang = k.a0 + phi
        se2 = x_p + k.radius * math.cos(ang)
        ze2 = z_p + k.radius * math.sin(ang)
        dv_in = 0.0
        if se2 > s_max:
            z_mid = 0.5 * (ze + ze2)
            # The opening turns up as the bucket curls, so the slab it takes deepens from
            # the opening's height at the digging attitude to twice that at carry.
            mouth = k.mouth * (1.0 + phi / k.curl_max)
            kk = k_lo
            while kk < cell_u.shape[0] and cell_u[kk] - cell_half < se2:
                lo = cell_u[kk] - cell_half
                f_old = min(max((s_max - lo) / (2.0 * cell_half), 0.0), 1.0)
                f_new = min(max((se2 - lo) / (2.0 * cell_half), 0.0), 1.0)
                cut = (f_new - f_old) * min(max(cell_h[kk] - z_mid, 0.0), mouth)
                removed[kk] += cut
                heap_top[kk] += (f_new - f_old) * max(cell_h[kk] - z_mid - mouth, 0.0)
                dv_in += cut * cell_area
                if f_new >= 1.0 and kk == k_lo:
                    k_lo += 1
                kk += 1
            k_end = max(k_end, kk)
            # the edge height at which each surface bin was passed (the cut floor)
            i0 = max(int(math.ceil((s_max - u0) / du)), 0)
            i1 = min(int(math.floor((se2 - u0) / du)), zpass.shape[0] - 1)
            for i in range(i0, i1 + 1):
                zpass[i] = z_mid
            s_max = se2
        # Overburden: soil standing above the opening over the bucket's length falls in as
        # the mouth turns up, in proportion to the curl still to come (a taller face feeds
        # the bucket from above).
        if wdot > 0.0 and phi < k.curl_max:
            share = min(wdot * h / max(k.curl_max - (phi - wdot * h), 1e-9), 1.0)
            for kk in range(k_end):
                if heap_top[kk] > 0.0 and cell_u[kk] >= se2 - k.wall_len:
                    fall = share * heap_top[kk]
                    heap_top[kk] -= fall
                    removed[kk] += fall
                    dv_in += fall * cell_area
        v_in += dv_in
        # Retention: once the bucket holds what its digging attitude retains, a growing
        # share of the incoming soil lands on the heap's slopes and runs off the sides, all
        # of it at the heaped capacity; what the bucket cannot hold at its attitude is
        # pushed ahead of the lip, and enters as it curls.
        cap = _capacity(phi, k)
        onset = k.cap_dig / k.cap_heap
        side = dv_in * _smoothstep((v_b / k.cap_heap - onset) / (1.0 - onset))
        v_side += side
        total = v_b + v_f + dv_in - side
        v_b = min(total, cap)
        v_f = total - v_b
        if rows < trace.shape[0]:
            vals = (t, se2, ze2, v, res, f, zdot, wdot, phi, v_b, p_trac, p_hyd, f_adh)
            for c in range(len(vals)):
                trace[rows, c] = vals[c]
            rows += 1
        if done:
            break
    t_dig = t
    # Breakout: curl to carry and lift the edge clear of the soil ahead (a smooth maximum
    # over it), at the pump-flow limits or the engine's power, whichever is slower.
    ang = k.a0 + phi
    se = x_p + k.radius * math.cos(ang)
    ze = z_p + k.radius * math.sin(ang)
    nf = k.n_flank
    nb = s.shape[1] - 2 * nf
    acc_e = 0.0
    n_e = 0
    for m in range(7):
        for j in range(nf, nf + nb):
            acc_e += math.exp(k.smooth_k * _interp(s, u0, du, se + 0.05 * m, j))
            n_e += 1
    z_top = math.log(acc_e / n_e) / k.smooth_k + k.clearance
    rise = max(z_top - ze, 0.0)
    curl_left = k.curl_max - phi
    m_load = k.rho * v_b
    lift_e = (k.bucket_mass + m_load) * k.g * rise
    curl_e = m_load * k.g * k.load_arm * k.radius * (math.sin(k.a0 + k.curl_max) - math.sin(ang))
    energy = lift_e + max(curl_e, 0.0)
    t_b = max(rise / k.raise_rate, curl_left / k.curl_rate, energy / (k.eta_hyd * k.power))
    out = np.array([t_dig + t_b, work + energy, v_b, v_f, v_side, v_in, s_max, ze,
                    t_dig, float(steps), float(event), float(rows)])
    return removed, out
