"""The wheel loader's driveline: engine power to tractive force, and what it costs.

A torque converter and a gearbox sit between the engine and the wheels. The
converter multiplies torque at low speed ratio ν = v / v_c (v_c: the vehicle
speed at which turbine and pump turn equally in the gear in use), and it slips:
its efficiency is η_tc = ν · μ(ν), with the torque ratio μ falling linearly
from the stall ratio μ₀ at ν = 0 to 1 at the coupling point ν_c, and μ = 1
above it (the Trilok characteristic; Naunheimer et al., *Automotive
Transmissions*, Springer 2011, ch. 8). The engine is taken to run at its rated
speed through the loading cycle (it must, to supply the hydraulics), so the
engine power a tractive force f at speed v draws is

    P_in(f, v) = f · v_c / (η_g · μ(v / v_c))          (f ≥ 0)

finite at stall (f v_c / (η_g μ₀): the converter turns it all into heat), and
the tractive force the engine can supply is P_engine η_g μ(ν) / v_c. Loaders
dig in first gear and drive their V-turns in second; that is the only
difference between the two uses here. Pure functions of floats, compiled
with Numba where it is installed (both the loading simulator's and the
V-turn's integration loops call them).
"""

from __future__ import annotations

from wlplan.models import machine as mc
from wlplan.models.jit import jit


@jit
def torque_ratio(nu: float, stall_ratio: float, coupling: float) -> float:
    """Converter torque ratio μ(ν) ≥ 1 at speed ratio ν ≥ 0 (linear to the coupling point)."""
    if nu >= coupling:
        return 1.0
    return stall_ratio - (stall_ratio - 1.0) * nu / coupling


@jit
def engine_power(f: float, v: float, v_couple: float, stall_ratio: float, coupling: float,
                 gear_eff: float) -> float:
    """Engine power [W] drawn by tractive force f [N] ≥ 0 at speed v [m/s] ≥ 0."""
    if f <= 0.0:
        return 0.0
    return f * v_couple / (gear_eff * torque_ratio(v / v_couple, stall_ratio, coupling))


@jit
def max_force(v: float, power: float, v_couple: float, stall_ratio: float, coupling: float,
              gear_eff: float) -> float:
    """Largest tractive force [N] an engine of ``power`` [W] drives at speed v [m/s]."""
    return power * gear_eff * torque_ratio(v / v_couple, stall_ratio, coupling) / v_couple


# Defaults (docs/simulator.md, "Driveline"); first gear digs, second drives the V-turns.
STALL_RATIO = mc.TC_STALL_RATIO
COUPLING = mc.TC_COUPLING_POINT
GEAR_EFF = mc.GEAR_EFFICIENCY
V_COUPLE_DIG = mc.V_COUPLE_GEAR1
V_COUPLE_TRAVEL = mc.V_COUPLE_GEAR2
