"""A vessel's plant as the controller's shell drives it: its motion and one step of it.

The controller never sees this: it has its own nominal model (common.plant.model) and what its
sensors measure. The plant is the world's side, and may be richer than that model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from flotilla.common.plant.disturbance import Disturbance, NoDisturbance
from flotilla.common.plant.environment import Environment
from flotilla.common.plant.hull import Hull, as_eq1, hull_derivative_in, hull_rk4_step, nominal
from flotilla.common.plant.model import (
    Vec3,
    VesselParams,
    VesselState,
    derivative,
    motion_of,
    rk4_step,
)

Derivative = tuple[float, float, float, float, float, float]


class Plant(Protocol):
    """The plant under the scaled inputs of eq. 1 (tau1 = surge force / nominal m11, tau2 = yaw
    moment / nominal m33: the units the controller computes in)."""

    def derivative(self, s: VesselState, tau1: float, tau2: float, t: float) -> Derivative:
        """d/dt [x, y, theta, vx, vy, omega] with the body velocity over ground."""
        ...

    def step(self, s: VesselState, tau1: float, tau2: float, t: float, dt: float) -> VesselState:
        """The state at t + dt with the inputs held over the step."""
        ...


@dataclass(frozen=True, slots=True)
class Eq1Plant:
    """The paper's plant: eq. 1 itself, in still water, under its bounded disturbance."""

    params: VesselParams
    disturbance: Disturbance = field(default_factory=NoDisturbance)

    def derivative(self, s: VesselState, tau1: float, tau2: float, t: float) -> Derivative:
        return derivative(self.params, s, tau1, tau2, self.disturbance(t))

    def step(self, s: VesselState, tau1: float, tau2: float, t: float, dt: float) -> VesselState:
        return rk4_step(self.params, s, tau1, tau2, t, dt, self.disturbance)


def plant_motion(
    plant: Plant, s: VesselState, tau1: float, tau2: float, t: float
) -> tuple[Vec3, Vec3]:
    """q' = R(theta) nu and q'' = R(theta) a under the plant: what the vessel's navigation
    sensors (GNSS/INS, IMU) measure of its own motion."""
    return motion_of(s, plant.derivative(s, tau1, tau2, t))



@dataclass(frozen=True, slots=True)
class HullPlant:
    """A hull (common.plant.hull) in its surroundings, under the controller's scaled inputs:
    the thrusters deliver force = tau1 m11 and moment = tau2 m33 of the controller's nominal
    model, whatever the hull's own inertia is."""

    hull: Hull
    environment: Environment
    force_per_tau1: float
    moment_per_tau2: float

    def derivative(self, s: VesselState, tau1: float, tau2: float, t: float) -> Derivative:
        h = self.hull
        return hull_derivative_in(h, h.windage, s, tau1 * self.force_per_tau1,
                                  tau2 * self.moment_per_tau2, self.environment.sea_at(t))

    def step(self, s: VesselState, tau1: float, tau2: float, t: float, dt: float) -> VesselState:
        return hull_rk4_step(
            self.hull, s, tau1 * self.force_per_tau1, tau2 * self.moment_per_tau2, t, dt,
            self.environment,
        )


def plant_for(hull: Hull, model: VesselParams, environment: Environment) -> Plant:
    """The plant of a vessel of `hull` whose controller's model is `model`: eq. 1 itself where
    the hull is that model in still water (the paper's case, on the fast hand-written path),
    else the hull in its surroundings."""
    calm = environment.current.peak_speed_m_s == 0.0 and environment.wind is None
    if calm and nominal(hull) == model and hull == as_eq1(hull):
        return Eq1Plant(model, environment.disturbance)
    return HullPlant(hull, environment, model.m11, model.m33)
