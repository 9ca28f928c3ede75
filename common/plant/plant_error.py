"""A plant that is not its controller's model: each parameter off by a seeded random factor.

What Monte-Carlo robustness studies draw: every hydrodynamic coefficient of a hull (inertia,
linear and nonlinear damping, coupling) multiplied by its own factor, uniform in
[1 - fraction, 1 + fraction], while the vessel's controller keeps the nominal values. The
draw is a function of (seed, vessel) alone, so every process that steps the vessel builds the
same plant.
"""

from __future__ import annotations

import random
from dataclasses import replace

from flotilla.common.plant.hull import Hull

# every coefficient of the model; size, limits and windage are the vessel's, not the model's
MODEL_FIELDS = (
    "m11", "m22", "m33", "m23", "d11", "d22", "d33", "d23", "d32",
    "x_uu", "x_uuu", "y_vv", "y_rv", "y_vr", "y_rr", "n_vv", "n_rv", "n_vr", "n_rr",
)
MAX_FRACTION = 0.9  # a factor of at least 0.1: a mass or a damping stays positive


def error_factors(fraction: float, seed: int, vessel: int) -> dict[str, float]:
    """The factor of each of MODEL_FIELDS for `vessel` under `seed`."""
    if not 0.0 <= fraction <= MAX_FRACTION:
        raise ValueError(f"plant error {fraction} is not within [0, {MAX_FRACTION}]")
    rng = random.Random(f"flotilla-plant-error/{seed}/{vessel}")
    return {name: 1.0 + fraction * rng.uniform(-1.0, 1.0) for name in MODEL_FIELDS}


def perturbed(hull: Hull, fraction: float, seed: int, vessel: int) -> Hull:
    """`hull` with each coefficient off by its factor (fraction 0: the hull itself).

    A draw that leaves the hull unstable at rest (possible for strongly coupled hulls) raises
    the hull's own ValueError naming the field."""
    if fraction == 0.0:
        return hull
    factors = error_factors(fraction, seed, vessel)
    return replace(hull, **{k: getattr(hull, k) * f for k, f in factors.items()})
