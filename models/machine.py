"""Constants of the Komatsu WA320-7 class wheel loader and of the gravel (SPEC §2, §6).

One place for every physical constant that more than one model uses, each with
its unit and where the value comes from.
"""

G = 9.81  # m/s², standard gravity

# --- machine -------------------------------------------------------------------
MASS_VEHICLE = 15_200.0  # kg, WA320-7 operating mass (SPEC §2, paper §4.2)
ENGINE_POWER = 124_000.0  # W, WA320-7 net flywheel power 124 kW (Komatsu spec sheet)
DRIVE_EFFICIENCY = 0.8  # -, converter + gearbox at their best point (≈ 0.92 × 0.87)
WHEEL_POWER = ENGINE_POWER * DRIVE_EFFICIENCY  # W, most traction power the wheels get
TRACTION_COEFF = 0.65  # -, tyre–gravel adhesion; SPEC §6 gives 0.6–0.8 for loose gravel
TRACTION_MAX = TRACTION_COEFF * MASS_VEHICLE * G  # N, ≈ 97 kN adhesion-limited tractive effort
ROLLING_COEFF = 0.01  # -, μ_r on a prepared gravel surface (paper §4.2)
THROTTLE_RATE = 2.0  # 1/s, max rate of throttle increase (paper §4.2)

# --- driveline (models.driveline; docs/simulator.md, "Driveline") ---------------------
TC_STALL_RATIO = 2.5  # -, torque-converter stall torque ratio μ₀ (Trilok converters 2–3)
TC_COUPLING_POINT = 0.85  # -, speed ratio where the converter turns coupling (μ = 1)
GEAR_EFFICIENCY = 0.92  # -, gearbox, axles and final drives (≈ 0.98 per stage, 4 stages)
V_COUPLE_GEAR1 = 2.2  # m/s, vehicle speed at speed ratio 1 in 1st gear (top ≈ 7.5 km/h)
V_COUPLE_GEAR2 = 4.5  # m/s, the same in 2nd gear (top ≈ 15 km/h), the V-turn gear

# --- bucket ----------------------------------------------------------------------
BUCKET_WIDTH = 2.6  # m, WA320-7 general-purpose bucket width ≈ 2.6 m (SPEC §2)
BUCKET_CAPACITY = 3.0  # m³, heaped capacity (SPEC §2)
BUCKET_RADIUS = 1.2  # m, pivot-to-cutting-edge distance; bucket depth of a 3 m³ bucket
BUCKET_ASSEMBLY_MASS = 2_400.0  # kg, bucket + share of boom lifted by the lift cylinders

# --- soil ------------------------------------------------------------------------
SOIL_DENSITY = 1727.0  # kg/m³, gravel bulk density of the paper's predecessor (SPEC §2)
REPOSE_ANGLE_DEG = 32.0  # degrees, gravel angle of repose (SPEC §2)
