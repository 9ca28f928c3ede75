"""Seeded random draws for Monte-Carlo studies: initial poses, the current, the model error.

Each kind of draw has its own random stream of the study's seed, so that drawing one more
kind (a current, say) leaves the others' draws as they were; the same seed, the same draws.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from flotilla.common.plant.current import Current
from flotilla.common.plant.model import Vec3
from flotilla.common.scenario.scenario import (
    Scenario,
    with_current,
    with_initial_poses,
    with_plant,
)
from flotilla.common.scenario.sea import PlantConfig

# the streams of a study's seed (the poses' is the seed itself, as it always was)
_CURRENT_STREAM = 1
_PLANT_STREAM = 2
FULL_TURN_DEG = 360.0


@dataclass(frozen=True, slots=True)
class PoseBox:
    """Positions uniform in [x_min, x_max] x [y_min, y_max], headings uniform in the range."""

    x_min: float = -5.0
    x_max: float = 5.0
    y_min: float = -5.0
    y_max: float = 5.0
    heading_min: float = -np.pi
    heading_max: float = np.pi

    def __post_init__(self) -> None:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(
                f"empty box: x [{self.x_min}, {self.x_max}] y [{self.y_min}, {self.y_max}]"
            )
        if not self.heading_min <= self.heading_max:
            raise ValueError(f"empty heading range [{self.heading_min}, {self.heading_max}]")


def draw_initial_poses(
    vessels: Sequence[int], box: PoseBox, seed: int, draws: int
) -> list[dict[int, Vec3]]:
    """`draws` sets of initial poses for `vessels`; the same seed gives the same sets."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        poses = {}
        for v in vessels:
            x = float(rng.uniform(box.x_min, box.x_max))
            y = float(rng.uniform(box.y_min, box.y_max))
            th = float(rng.uniform(box.heading_min, box.heading_max))
            poses[v] = (x, y, th)
        out.append(poses)
    return out


def draw_currents(base: Current, max_speed: float, seed: int, draws: int) -> list[Current]:
    """`draws` currents, each of a speed uniform in [0, max_speed] m/s towards a direction
    uniform in [0, 360) degrees; `base`'s slow variation, if any, is kept."""
    rng = np.random.default_rng([seed, _CURRENT_STREAM])
    out = []
    for _ in range(draws):
        speed = float(rng.uniform(0.0, max_speed))
        towards = float(rng.uniform(0.0, FULL_TURN_DEG))
        out.append(replace(base, speed_m_s=speed, towards_deg=towards))
    return out


def error_seed(seed: int, draw: int) -> int:
    """The [plant] error_seed of draw number `draw` of a study seeded `seed`: a function of
    the two alone, within [0, 2**63 - 1]."""
    state = np.random.SeedSequence([seed, _PLANT_STREAM, draw]).generate_state(1, np.uint64)
    return int(state[0]) >> 1


def draw_plants(base: PlantConfig, fraction: float, seed: int, draws: int) -> list[PlantConfig]:
    """`draws` plants, `base`'s model each off by `fraction` (0: none) under its own seed."""
    return [replace(base, error=fraction, error_seed=error_seed(seed, k)) for k in range(draws)]


@dataclass(frozen=True, slots=True)
class DrawPlan:
    """What each draw of a study changes; None keeps the scenario's own."""

    draws: int
    seed: int = 0
    box: PoseBox | None = field(default_factory=PoseBox)  # None: the scenario's poses
    model_error: float | None = None  # every draw's [plant] error, each its own error_seed
    current_max: float | None = None  # every draw a current of [0, current_max] m/s


@dataclass(frozen=True, slots=True)
class Draw:
    scenario: Scenario
    poses: dict[int, Vec3] | None  # the drawn initial poses; None: the scenario's own


def draw_scenarios(scenario: Scenario, plan: DrawPlan, which: range | None = None) -> list[Draw]:
    """The study's `plan.draws` scenarios (or those of the draw numbers in `which`): `scenario`
    with what `plan` draws changed. Every draw is drawn, so that draw i is the same whatever
    `which` is."""
    n, seed = plan.draws if which is None else which.stop, plan.seed
    poses: list[dict[int, Vec3] | None] = [None] * n
    if plan.box is not None:
        poses = list(draw_initial_poses(sorted(scenario.followers), plan.box, seed, n))
    currents: list[Current | None] = [None] * n
    if plan.current_max is not None:
        currents = list(draw_currents(scenario.sea.current, plan.current_max, seed, n))
    plants: list[PlantConfig | None] = [None] * n
    if plan.model_error is not None:
        plants = list(draw_plants(scenario.sea.plant, plan.model_error, seed, n))
    out = []
    if which is not None:
        poses = [poses[i] for i in which]
        currents = [currents[i] for i in which]
        plants = [plants[i] for i in which]
    for p, c, pl in zip(poses, currents, plants, strict=True):
        sc = scenario if p is None else with_initial_poses(scenario, p)
        sc = sc if c is None else with_current(sc, c)
        out.append(Draw(sc if pl is None else with_plant(sc, pl), p))
    return out
