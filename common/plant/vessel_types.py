"""The bundled vessel types: hulls (hull.py) a scenario can name, each number with its source.

"paper"       the paper's model ship: eq. 1 as it stands (diagonal, linear).
"cybership2"  CyberShip II, the 1:70 supply-ship model of NTNU's Marine Cybernetics Laboratory,
              identified by Skjetne, Smogeli and Fossen (2004); coupled and nonlinear.
"usv2m"       a 2 m catamaran USV, the Maritime Robotics Otter as Fossen models it.

hull.top_speed(h) gives each one's steady speed through the water at full thrust.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from flotilla.common.plant.hull import Hull, from_params
from flotilla.common.plant.model import PAPER_PARAMS

# --- paper -----------------------------------------------------------------------------------
# m11 ... d33: eq. 1's values (model.VesselParams, the paper's). Flotilla's paper scenario limits
# the scaled inputs to tau1 <= 5.0 and tau2 <= 2.0 (launch/scenarios/paper.toml), so the limits
# are 5.0 m11 N and 2.0 m33 N m. Assumed (the paper gives no size): a 1.6 kg model ship 0.4 m by
# 0.2 m, as the scenario's 0.2 m hull radius has it, with some 5 cm of freeboard and
# superstructure, hence A_F = 0.2 x 0.05 and A_L = 0.4 x 0.05 m^2. Cruise: the paper's leader,
# 0.7 m x 1.25 rad/s on its circle.
PAPER = from_params(
    PAPER_PARAMS,
    name="paper",
    length_m=0.4,
    beam_m=0.2,
    surge_force_max_n=5.0 * PAPER_PARAMS.m11,
    yaw_moment_max_nm=2.0 * PAPER_PARAMS.m33,
    frontal_area_m2=0.2 * 0.05,
    lateral_area_m2=0.4 * 0.05,
    cruise_speed_m_s=0.7 * 1.25,
)

# --- cybership2 ------------------------------------------------------------------------------
# Skjetne, Smogeli and Fossen (2004), "A nonlinear ship manoeuvering model: identification and
# adaptive control with experiments for a model ship", Modeling, Identification and Control
# 25(1): m = 23.8 kg, I_z = 1.76 kg m^2, x_g = 0.046 m,
# X_u. = -2.0, Y_v. = -10.0, Y_r. = N_v. = 0, N_r. = -1.0; so m11 = m - X_u. = 25.8,
# m22 = m - Y_v. = 33.8, m23 = m x_g - Y_r. = 1.0948, m33 = I_z - N_r. = 2.76.
# Damping: X_u = -0.72253, X_|u|u = -1.32742, X_uuu = -5.86643; Y_v = -0.88965,
# Y_|v|v = -36.47287, Y_r = -7.250, Y_|r|v = -0.805, Y_|v|r = -0.845, Y_|r|r = -3.45;
# N_v = 0.03130, N_|v|v = 3.95645, N_r = -1.900, N_|r|v = 0.130, N_|v|r = 0.080, N_|r|r = -0.75.
# L = 1.255 m, B = 0.29 m; limits 2.0 N and 1.5 N m, the limits the model is commonly
# simulated with.
# Assumed windage: 0.1 m mean height above water over the beam and the length.
# Not passive: D_L + D_L^T has a negative eigenvalue (d23 = 7.25 against d22 = 0.89 and
# d33 = 1.9), so sway and yaw of opposite sense can gain kinetic energy unforced; the linear
# model is still stable at rest (M^-1 D_L has eigenvalues 0.604, 0.034, 0.028 1/s). No cruise
# speed is given.
_M_CS2 = 23.8
_XG_CS2 = 0.046
CYBERSHIP2 = Hull(
    name="cybership2",
    m11=_M_CS2 + 2.0,
    m22=_M_CS2 + 10.0,
    m23=_M_CS2 * _XG_CS2,  # - Y_r. = 0
    m33=1.76 + 1.0,
    d11=0.72253,
    d22=0.88965,
    d23=7.250,
    d32=-0.03130,
    d33=1.900,
    x_uu=-1.32742,
    x_uuu=-5.86643,
    y_vv=-36.47287,
    y_rv=-0.805,
    y_vr=-0.845,
    y_rr=-3.45,
    n_vv=3.95645,
    n_rv=0.130,
    n_vr=0.080,
    n_rr=-0.75,
    length_m=1.255,
    beam_m=0.29,
    surge_force_max_n=2.0,
    yaw_moment_max_nm=1.5,
    frontal_area_m2=0.29 * 0.1,
    lateral_area_m2=1.255 * 0.1,
)

# --- usv2m -----------------------------------------------------------------------------------
# The Otter USV (L = 2.0 m, B = 1.08 m, two pontoons 0.25 m wide at +-0.395 m) as Fossen's
# Python Vehicle Simulator (otter.py) models it, by its "best practice" rules. Not from Clarke,
# Gedling and Hine (1983, clarke83.py): their monohull regressions, at this catamaran's
# L/B = 1.85 and B/T = 5.5, give a sway added mass of the wrong sign and a negative total yaw
# inertia (m33 = 20 - 38 kg m^2; tests/test_vessel_types.py shows it).
_G = 9.81
_RHO = 1025.0
_L_OTTER = 2.0
_M_HULL = 55.0  # kg, the hull
_M_PAYLOAD = 25.0  # kg, at x = 0.05 m
_M_OTTER = _M_HULL + _M_PAYLOAD
_XG_OTTER = (_M_HULL * 0.2 + _M_PAYLOAD * 0.05) / _M_OTTER  # hull CG at x = 0.2 m: 0.153 m
# yaw inertia about the CG: the hull's radius of gyration 0.25 L, plus the parallel-axis terms
# otter.py adds (the hull's mass at the combined x_g, the payload at its own x): 15.10 kg m^2
_IZ_CG = _M_HULL * (0.25 * _L_OTTER) ** 2 + _M_HULL * _XG_OTTER**2 + _M_PAYLOAD * 0.05**2
_IZ_OTTER = _IZ_CG + _M_OTTER * _XG_OTTER**2  # about the origin, midships: 16.98 kg m^2
# added mass by the rules of thumb: X_u. = -0.1 m, Y_v. = -1.5 m (m the hull's), N_r. = -1.7 I_z
_M11_OTTER = _M_OTTER + 0.1 * _M_HULL
_M22_OTTER = _M_OTTER + 1.5 * _M_HULL
_M33_OTTER = _IZ_OTTER + 1.7 * _IZ_CG
# otter.py's experimental propeller data: 24.4 kgf ahead from both, 13.6 kgf astern from both
_THRUST_AHEAD_N = 0.5 * 24.4 * _G  # one propeller: 119.7 N
_THRUST_ASTERN_N = 0.5 * 13.6 * _G  # one propeller: 66.7 N
_Y_PROPELLER = 0.395  # m, each propeller from the centreline
_U_MAX = 6.0 * 0.5144  # m/s, 6 knots at full thrust
# Hoerner's cross-flow drag on the strips of one pontoon (otter.py's crossFlowDrag), where it
# is exact: pure sway, Y = -k L |v| v, and pure yaw, N = -k (L^4 / 32) |r| r, with
# k = 1/2 rho T C_D, draft T = m / (rho 2 C_b B_pont L) = 0.195 m (C_b = 0.4) and C_D = 1.0 from
# Hoerner's curve at B_pont / 2T = 0.64. Its sway-yaw cross terms are left out: they are not of
# Skjetne's |v| r, |r| v form.
_DRAFT_OTTER = _M_OTTER / (_RHO * 2.0 * 0.4 * 0.25 * _L_OTTER)
_K_CROSSFLOW = 0.5 * _RHO * _DRAFT_OTTER * 1.0
USV2M = Hull(
    name="usv2m",
    m11=_M11_OTTER,
    m22=_M22_OTTER,
    m23=_M_OTTER * _XG_OTTER,
    m33=_M33_OTTER,
    # X_u set so that full thrust balances at U_max; sway and yaw time constants of 1 s
    d11=2.0 * _THRUST_AHEAD_N / _U_MAX,
    d22=_M22_OTTER / 1.0,
    d33=_M33_OTTER / 1.0,
    y_vv=-_K_CROSSFLOW * _L_OTTER,
    # otter.py's quadratic yaw damping, N_|r|r = -10 d33, and the cross-flow's
    n_rr=-10.0 * _M33_OTTER - _K_CROSSFLOW * _L_OTTER**4 / 32.0,
    length_m=_L_OTTER,
    beam_m=1.08,
    surge_force_max_n=2.0 * _THRUST_AHEAD_N,
    # a pure couple (no net surge): one propeller ahead, one astern, limited by the astern thrust
    yaw_moment_max_nm=2.0 * _Y_PROPELLER * _THRUST_ASTERN_N,
    # assumed: some 0.3 m of pontoon, deck and payload above water over the beam and the length
    frontal_area_m2=1.08 * 0.3,
    lateral_area_m2=_L_OTTER * 0.3,
    # otter.py's default pilot surge force, 120 N, makes 1.55 m/s (3 knots) through still water
    cruise_speed_m_s=120.0 / (2.0 * _THRUST_AHEAD_N / _U_MAX),
)

VESSEL_TYPES: Mapping[str, Hull] = MappingProxyType(
    {h.name: h for h in (PAPER, CYBERSHIP2, USV2M)}
)
