"""What a scenario may ask for: the range of every number in a scenario file, and the limits
of a run as a whole (pure, no I/O).

The ranges are physical plausibility, not only finiteness: a finite but absurd number (a pose
1e308 m away, a rate of 1e300 rad/s) would overflow to inf or NaN further down, or make a run
that never ends. They are wide enough for any model ship the paper's model describes, and each
error states the range it was held against. `common.scenario.parse` reads every number through this
table, keyed by the field's own name (the last part of its key path: `follower[2].pose` is
`pose`); the command-line flags that override a field (`--delay`, `--loss`, ...) use the same
entry, so a flag and a file agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Bound:
    """low <= x <= high (low < x when open_low), in `unit`; `inf_ok`: +inf too (no limit)."""

    low: float
    high: float
    unit: str = ""
    open_low: bool = False
    inf_ok: bool = False

    def describe(self) -> str:
        left = "(" if self.open_low else "["
        unit = f" {self.unit}" if self.unit else ""
        also = ", or inf" if self.inf_ok else ""
        return f"within {left}{self.low:g}, {self.high:g}]{unit}{also}"

    def problem(self, x: float) -> str | None:
        """Why x is out of range, or None if it is within."""
        if math.isnan(x):
            return f"{x} is not a number: must be {self.describe()}"
        if x == math.inf and self.inf_ok:
            return None
        below = x <= self.low if self.open_low else x < self.low
        if below or x > self.high:
            shown = f"{x:g}"
            if float(shown) != x:  # 100000.3 is not 100000, which would look in range
                shown = repr(x)
            return f"{shown} is out of range: must be {self.describe()}"
        return None


POSITION_M = 1e5  # every coordinate (poses, slots, paths, waypoints): 100 km from the origin
HEADING_RAD = 1e3  # an unwrapped heading: some 160 turns
SPEED_M_S = 100.0  # a model ship does 1-2 m/s
TURN_RATE_RAD_S = 100.0
FORCE = 1e3  # N or N m: disturbances (the paper's actuator limits are 5 N and 2 N m)
DELAY_MS = 60_000.0
TIME_S = 86_400.0  # one day: the longest run, and any time within one
RATE_RAD_S = 10.0  # a reference path's angular rate (the paper's circle: 1.25 rad/s)
GAIN = 1e3
SEED = 2**63 - 1

_PROBABILITY = Bound(0.0, 1.0)

FIELDS: dict[str, Bound] = {
    # the run
    "dt": Bound(1e-4, 1.0, "s"),
    "duration": Bound(0.0, TIME_S, "s", open_low=True),
    # [model], eq. 1: inertia (kg; kg m^2 for m33) and damping (kg/s; kg m^2/s for d33)
    # (and dt * d_ii / m_ii <= STIFFNESS: see there)
    **{f"m{i}{i}": Bound(0.01, 1e4, "kg or kg m^2") for i in (1, 2, 3)},
    **{f"d{i}{i}": Bound(0.0, 1e4, "kg/s or kg m^2/s", open_low=True) for i in (1, 2, 3)},
    # [controller]
    "lambda": Bound(0.0, GAIN, open_low=True),
    "k1": Bound(0.0, GAIN, open_low=True),
    "k2": Bound(0.0, GAIN, open_low=True),
    "c": Bound(0.0, GAIN, open_low=True),
    "kappa": Bound(0.0, GAIN),
    "boundary_layer": Bound(0.0, GAIN),
    "singularity_eps": Bound(0.0, TURN_RATE_RAD_S, "rad/s"),
    # (and a step of full thrust changes the speed by at most SPEED_M_S, TURN_RATE_RAD_S; no
    # inf, the paper's "no limit": unlimited thrust made the paper's own fleet diverge to NaN
    # within 0.2 s from large_fleet's start, found by tests/test_scenario_mutations.py)
    "tau1_max": Bound(0.0, 1e6, "N", open_low=True),
    "tau2_max": Bound(0.0, 1e6, "N m", open_low=True),
    "jerk_filter_s": Bound(0.0, 10.0, "s"),
    "switch_blend": Bound(0.0, 10.0),
    "estimate_time_constant_s": Bound(0.0, 1e3, "s"),
    # [vessel_types.NAME]: a hull's fields (common.plant.hull.Hull), SI units
    **{f"hull.{k}": Bound(0.01, 1e6, "kg or kg m^2") for k in ("m11", "m22", "m33")},
    **{f"hull.{k}": Bound(0.0, 1e6, "kg/s or kg m^2/s", open_low=True)
       for k in ("d11", "d22", "d33")},
    **{f"hull.{k}": Bound(-1e6, 1e6) for k in (
        "m23", "d23", "d32", "x_uu", "x_uuu", "y_vv", "y_rv", "y_vr", "y_rr", "n_vv", "n_rv",
        "n_vr", "n_rr")},
    "hull.length_m": Bound(0.0, 500.0, "m", open_low=True),
    "hull.beam_m": Bound(0.0, 100.0, "m", open_low=True),
    "hull.surge_force_max_n": Bound(0.0, 1e7, "N", open_low=True),
    "hull.yaw_moment_max_nm": Bound(0.0, 1e8, "N m", open_low=True),
    "hull.frontal_area_m2": Bound(0.0, 1e4, "m^2"),
    "hull.lateral_area_m2": Bound(0.0, 1e4, "m^2"),
    **{f"hull.wind_c{k}": Bound(0.0, 2.0) for k in "xyn"},
    "hull.cruise_speed_m_s": Bound(0.0, SPEED_M_S, "m/s"),
    # [plant], [current], [wind]
    "plant.error": Bound(0.0, 0.9),
    "current.speed": Bound(0.0, 10.0, "m/s"),
    "towards_deg": Bound(-360.0, 360.0, "degrees"),
    "current.period_s": Bound(0.0, TIME_S, "s", open_low=True),
    "current.speed_fraction": Bound(0.0, 0.99),
    "current.swing_deg": Bound(0.0, 179.0, "degrees"),
    "wind.speed": Bound(0.0, 60.0, "m/s"),
    "min_water_speed": Bound(0.0, SPEED_M_S, "m/s", open_low=True),
    # [metrics] (final_window_s is also held to the run's duration)
    "tolerance_m": Bound(0.0, POSITION_M, "m", open_low=True),
    "final_window_s": Bound(0.0, TIME_S, "s", open_low=True),
    # [safety]
    "hull_radius_m": Bound(0.0, 100.0, "m"),
    "safety_distance_m": Bound(0.0, 1e3, "m"),
    "lookahead_m": Bound(0.0, 100.0, "m", open_low=True),
    "starboard_m": Bound(-100.0, 100.0, "m"),
    "barrier_rate": Bound(0.0, 100.0, "1/s", open_low=True),
    "share": Bound(0.0, 1.0, open_low=True),
    "surge_weight": Bound(0.0, 1e6, open_low=True),
    "yaw_weight": Bound(0.0, 1e6, open_low=True),
    "stale_accel_mps2": Bound(0.0, 1e3, "m/s^2"),
    "deflection": Bound(0.0, 100.0),
    # [sensing], [[obstacle]]
    "range_m": Bound(0.0, POSITION_M, "m", open_low=True),
    "rate_hz": Bound(0.0, 1e4, "Hz", open_low=True),
    "noise_m": Bound(0.0, 100.0, "m"),
    "noise_mps": Bound(0.0, 100.0, "m/s"),
    "dropout": _PROBABILITY,
    "timeout_s": Bound(0.0, TIME_S, "s", open_low=True),
    "latency_ms": Bound(0.0, 60_000.0, "ms"),
    "obstacle.radius_m": Bound(0.0, POSITION_M, "m", open_low=True),
    # [leader]
    "center": Bound(-POSITION_M, POSITION_M, "m"),
    "start": Bound(-POSITION_M, POSITION_M, "m"),
    "waypoints": Bound(-POSITION_M, POSITION_M, "m"),
    "radius": Bound(0.0, POSITION_M, "m", open_low=True),
    "half_width": Bound(0.0, POSITION_M, "m", open_low=True),
    "half_height": Bound(0.0, POSITION_M, "m", open_low=True),
    "turn_radius": Bound(0.0, POSITION_M, "m", open_low=True),
    "rate": Bound(0.0, RATE_RAD_S, "rad/s", open_low=True),
    "speed": Bound(0.0, SPEED_M_S, "m/s", open_low=True),
    "heading": Bound(-HEADING_RAD, HEADING_RAD, "rad"),
    "theta0": Bound(-HEADING_RAD, HEADING_RAD, "rad"),
    # [[follower]]: pose [x, y, theta], velocity [vx, vy, omega], slot [x, y]
    "pose": Bound(-POSITION_M, POSITION_M, "m (theta: rad)"),
    "slot": Bound(-POSITION_M, POSITION_M, "m"),
    "velocity": Bound(-SPEED_M_S, SPEED_M_S, "m/s (omega: rad/s)"),
    "weights": Bound(0.0, 1.0, open_low=True),
    # [disturbance]
    "value": Bound(-FORCE, FORCE, "N (N m for the yaw)"),
    "amplitude": Bound(0.0, FORCE, "N (N m for the yaw)"),
    "bound": Bound(0.0, FORCE, "N (N m for the yaw)"),
    "frequency_hz": Bound(0.0, 1e3, "Hz", open_low=True),
    "phase": Bound(-HEADING_RAD, HEADING_RAD, "rad"),
    # [network] and [[network.link]]
    "delay_ms": Bound(0.0, DELAY_MS, "ms"),
    "jitter_ms": Bound(0.0, DELAY_MS, "ms"),
    "reorder_ms": Bound(0.0, DELAY_MS, "ms"),
    "loss": _PROBABILITY,
    "duplicate": _PROBABILITY,
    "reorder": _PROBABILITY,
    "p_enter": _PROBABILITY,
    "p_exit": _PROBABILITY,
    "loss_bad": _PROBABILITY,
    "loss_good": _PROBABILITY,
    "from_s": Bound(0.0, TIME_S, "s"),
    "until_s": Bound(0.0, TIME_S, "s", open_low=True, inf_ok=True),
    "stale_after_s": Bound(0.0, 3600.0, "s", open_low=True),
    "lost_after_s": Bound(0.0, 3600.0, "s", open_low=True),
    "max_kbit_s": Bound(0.0, 1e6, "kbit/s", open_low=True),
    # [[fault]], [[formation_change]]
    "at_s": Bound(0.0, TIME_S, "s"),
    "duration_s": Bound(0.0, TIME_S, "s", open_low=True, inf_ok=True),
    "change_duration_s": Bound(0.0, TIME_S, "s", open_low=True),  # a formation change's
}

# RK4 is stable on a decay rate d/m only while dt * d/m stays below 2.78, and accurate well
# below it (the paper's vessels: at most 0.064 at dt = 0.01 s); beyond, the plant's own
# integration diverges to inf whatever the controller does.
STIFFNESS = 1.0
# eq. 1's couplings, m22/m11, m11/m22 and |m11 - m22|/m33, scale one velocity by the product
# of two others: beyond this they outgrow any damping (the paper's vessels: 1.23, 0.81, 0.36)
COUPLING = 10.0

MAX_FOLLOWERS = 1_000  # the largest fleet benchmarked (BENCHMARKS.md): one process each
MAX_VESSEL_ID = 1_000_000
MAX_STEPS = 1_000_000  # duration / dt: at dt = 0.01 s, 10,000 s; a run always ends
# vessels x (steps + 1): the results hold every vessel's every step in memory (some hundreds
# of bytes each, BENCHMARKS.md); e.g. 1,000 followers for 100 s at dt = 0.01 s
MAX_VESSEL_STEPS = 10_000_000
MAX_TABLES = 1_000  # [[fault]], [[formation_change]], waypoints
MAX_NAME = 64

INTEGERS: dict[str, tuple[int, int]] = {
    "id": (1, MAX_VESSEL_ID),
    "vessel": (0, MAX_VESSEL_ID),
    "follower": (1, MAX_VESSEL_ID),
    "neighbour": (0, MAX_VESSEL_ID),
    "seed": (0, SEED),
    "error_seed": (0, SEED),
}
