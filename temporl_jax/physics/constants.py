"""Physical constants and the reference laser's defaults (PHYSICS.md).

Everything a user sees is in ps, ps^2, ps^3, ps^4, THz, nm; the traced
physics also runs in ps units, because in SI the w^4 term of the phase
(about 1e51) overflows float32.
"""

C = 299_792_458.0  # speed of light, m/s

N_SPECTRUM = 5000  # resampled spectrum grid
N_PAD = 30_000  # zero padding of the temporal profile (P/2 on each side)
M_TIME = N_SPECTRUM + N_PAD  # 35000 = 2^3 * 5^4 * 7 time samples

# Spectrum cut window of the measured L1 spectrum (THz).
SPECTRUM_WINDOW_THZ = (289.95, 291.91)
GAIN_WAVELENGTH_SHIFT_NM = 1.0  # the reference shifts the gain curve by +1 nm
GAIN_PASSES = 50  # regenerative amplifier passes: field * g^50

# Default laser parameters xi* (B, compressor GDD, TOD, FOD), user units.
B_INTEGRAL = 2.0
COMPRESSOR_PS = (-267.422, 2.384, -0.0954893)  # ps^2, ps^3, ps^4

# Feasible stretcher region (GDD ps^2, TOD ps^3, FOD ps^4): lower, upper.
BOUNDS_LOW_PS = (235.22, -100.3635, 0.04774465)
BOUNDS_HIGH_PS = (299.624, 95.5955, 0.14323395)

# Peak-intensity formula PI = 2E / (pi w0^2 integral(I dt)).
PULSE_ENERGY_J = 0.220
BEAM_WAIST_M = 12e-3
PI_DT_S = 7.3386e-14  # the reference's fixed trapezoid step

PS = 1e-12  # one picosecond in s
PS_UNITS = (PS**2, PS**3, PS**4)  # SI value of 1 ps^2, 1 ps^3, 1 ps^4

# What the model supports (make_params refuses values beyond; PHYSICS.md 4-5).
# Self-phase modulation beyond a few hundred rad broadens the spectrum out of
# the 5000-sample window (energy in its outer 5 %: 1e-5 of the total at
# B = 100 rad as at 2 rad, 8 % at 1000 rad), so B is capped with margin.
B_INTEGRAL_MAX_RAD = 100.0
# The compressor phase at the edge of the spectrum window, |w| <= 2 pi x
# 1.96 THz, stays within 1e5 rad: float32 still resolves it (ulp 0.008 rad),
# and the compressed pulse still fits the 2.57 ns time window (compressor GDD
# -2000 ps^2 fills it). Per coefficient: |GDD| w^2/2, |TOD| w^3/6, |FOD| w^4/24.
COMPRESSOR_PHASE_MAX_RAD = 1e5
OMEGA_EDGE_RAD_PER_PS = 2 * 3.141592653589793 * (SPECTRUM_WINDOW_THZ[1] - SPECTRUM_WINDOW_THZ[0])
COMPRESSOR_MAX_PS = tuple(COMPRESSOR_PHASE_MAX_RAD * k / OMEGA_EDGE_RAD_PER_PS ** (n + 2)
                          for n, k in enumerate((2, 6, 24)))  # ps^2, ps^3, ps^4: about 1319, 322, 105
# Reward scale: |c1|, |c2|, |termination penalty| <= 1e6 keep every reward
# finite in float32 ((0.2 c1)^2 <= 4e10; MDP-1's c2 L1 / l1_max with L1 <=
# 35000 samples and l1_max >= L1_MAX_MIN: <= 3.5e13).
REWARD_SCALE_MAX = 1e6
L1_MAX_MIN = 1e-3
FLOAT32_MAX = 3.4028234663852886e38
