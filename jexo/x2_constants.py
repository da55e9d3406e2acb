"""Public parameters of the Fourier ExoMotus X2 and the paper's controller constants.

Geometry, masses, limits and friction from CORC's ``config/x2_params.yaml`` (Apache-2.0);
controller constants from Vianello et al., Sec. II-D. Joint order is :data:`jexo.names.JOINTS`
(hip_l, hip_r, knee_l, knee_r) unless a name says otherwise.
"""

THIGH_LENGTH_M = 0.39
SHANK_LENGTH_M = 0.40

# Link masses [kg] (x2_params.yaml).
MASS_UPPER_THIGH_KG = 0.7
MASS_LOWER_THIGH_KG = 2.14
MASS_UPPER_SHANK_KG = 0.64
MASS_LOWER_SHANK_KG = 0.47
MASS_FOOT_KG = 1.25
MASS_BACKPACK_KG = 10.3

# Joint limits [deg], jexo convention (flexion positive; CORC's knee is -120..0).
HIP_LIMIT_DEG = (-40.0, 120.0)
KNEE_LIMIT_DEG = (0.0, 120.0)

# Safety limits.
TORQUE_LIMIT_NM = 100.0
VELOCITY_LIMIT_RAD_S = 4.5
GEAR_RATIO = 122.5

# Friction per joint in JOINTS order (hip_l, hip_r, knee_l, knee_r); the yaml lists
# left hip, left knee, right hip, right knee.
VISCOUS_FRICTION_NMS_RAD = (5.01, 4.30, 3.26, 4.45)
COULOMB_FRICTION_NM = (4.58, 3.25, 4.67, 5.16)

# Impedance scales (paper Sec. II-D): hip, knee.
K_S_HIP, K_S_KNEE = 80.0, 60.0  # Nm/rad
D_S_HIP, D_S_KNEE = 8.0, 6.0  # Nm s/rad
K_S = (K_S_HIP, K_S_HIP, K_S_KNEE, K_S_KNEE)
D_S = (D_S_HIP, D_S_HIP, D_S_KNEE, D_S_KNEE)
