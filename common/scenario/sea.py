"""The sea a scenario's fleet sails in, and its vessels' types: [vessel_types.NAME], [plant],
[current] and [wind], parsed strictly (docs/sea.md).

A follower names its type (`type = "cybership2"`, a bundled one or one of the scenario's
[vessel_types]); without one it is the scenario's [model] vessel, eq. 1 with [controller]'s
limits. Its controller always uses the diagonal eq. 1 parameters of its type (hull.nominal);
[plant] says what the vessel really is: its full hull ("full") or that same eq. 1 ("nominal"),
each coefficient off by a seeded random factor within +-error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, Literal, Protocol

from flotilla.common.control.reference import PathLike
from flotilla.common.plant.current import NO_CURRENT, Current, CurrentVariation
from flotilla.common.plant.disturbance import Disturbance
from flotilla.common.plant.hull import Hull, as_eq1, from_params, top_speed
from flotilla.common.plant.model import PAPER_PARAMS, VesselParams
from flotilla.common.plant.plant_error import perturbed
from flotilla.common.plant.vessel_types import PAPER, VESSEL_TYPES
from flotilla.common.plant.wind import Gusts, Wind
from flotilla.common.scenario.bounds import STIFFNESS
from flotilla.common.scenario.table import ScenarioError, Table, kind_of

PlantModel = Literal["full", "nominal"]
PLANT_MODELS: tuple[PlantModel, ...] = ("full", "nominal")
# the Hull fields a [vessel_types] table may set (name is the table's own)
HULL_FIELDS = tuple(f.name for f in fields(Hull) if f.name != "name")


class FollowerLike(Protocol):
    """What check_types reads of a follower (common.scenario.scenario.FollowerConfig)."""

    @property
    def hull(self) -> Hull: ...
    @property
    def disturbance(self) -> Disturbance: ...


@dataclass(frozen=True, slots=True)
class PlantConfig:
    """What each vessel really is (see the module docstring)."""

    model: PlantModel = "full"
    error: float = 0.0
    error_seed: int = 0


@dataclass(frozen=True, slots=True)
class WindConfig:
    """The mean wind (map frame, towards) and each vessel's own seeded gusts."""

    speed_m_s: float
    towards_deg: float
    gust_speed_m_s: float = 0.0
    gust_direction_deg: float = 0.0
    seed: int = 0

    def for_vessel(self, vessel: int) -> Wind:
        gusts = Gusts.seeded(self.gust_speed_m_s, self.gust_direction_deg, self.seed, vessel)
        return Wind(self.speed_m_s, self.towards_deg, gusts)


@dataclass(frozen=True, slots=True)
class Sea:
    current: Current = NO_CURRENT
    wind: WindConfig | None = None  # None: no air at all, as eq. 1 has it
    plant: PlantConfig = field(default_factory=PlantConfig)


def model_vessel(model: VesselParams, tau1_max: float, tau2_max: float) -> Hull:
    """The scenario's [model] vessel as a type: the bundled "paper" where it is the paper's
    own, else eq. 1 with [controller]'s (scaled) limits in the paper ship's hull."""
    hull = from_params(
        model, name="paper" if model == PAPER_PARAMS else "model",
        length_m=PAPER.length_m, beam_m=PAPER.beam_m,
        surge_force_max_n=tau1_max * model.m11, yaw_moment_max_nm=tau2_max * model.m33,
        frontal_area_m2=PAPER.frontal_area_m2, lateral_area_m2=PAPER.lateral_area_m2,
        cruise_speed_m_s=PAPER.cruise_speed_m_s,
    )
    return PAPER if hull == PAPER else hull


def parse_vessel_types(raw: Any) -> dict[str, Hull]:
    """The bundled types and the scenario's own [vessel_types.NAME] tables; a table may start
    from a bundled type (`base = "usv2m"`) and set any hull field (common.plant.hull.Hull)."""
    types = dict(VESSEL_TYPES)
    if not isinstance(raw, Mapping):
        raise ScenarioError("vessel_types", f"expected a table of types, got {kind_of(raw)}")
    for name, spec in raw.items():
        t = Table(spec, f"vessel_types.{name}")
        if name in VESSEL_TYPES:
            raise ScenarioError(t.path, f"{name!r} is a bundled type: name yours otherwise")
        base_name = t.string("base", "")
        base = VESSEL_TYPES.get(base_name) if base_name else None
        if base_name and base is None:
            raise ScenarioError(t.key("base"), f"unknown type {base_name!r}: {_known()}")
        values: dict[str, float] = {}
        for k in HULL_FIELDS:
            if t.has(k):
                values[k] = t.number(k, field=f"hull.{k}")
            elif base is None and k in _REQUIRED:
                raise ScenarioError(t.key(k), "missing value (or start from a `base` type)")
        t.done()
        try:
            types[name] = replace(base, name=name, **values) if base else Hull(name=name, **values)
        except ValueError as exc:
            raise ScenarioError(t.path, str(exc)) from None
    return types


_REQUIRED = tuple(f.name for f in fields(Hull) if f.name != "name" and f.default is MISSING)


def follower_type(t: Table, types: Mapping[str, Hull], default: Hull) -> Hull:
    name = t.string("type", "")
    if not name:
        return default
    if name == default.name:
        return default
    if name not in types:
        raise ScenarioError(t.key("type"), f"unknown vessel type {name!r}: {_known(types)}")
    return types[name]


def _known(types: Mapping[str, Hull] = VESSEL_TYPES) -> str:
    return "the types are " + ", ".join(sorted(types))


def parse_current(t: Table) -> Current:
    speed = t.number("speed", 0.0, field="current.speed")
    towards = t.number("towards_deg", 0.0, field="towards_deg")
    variation = None
    if t.has("period_s"):
        variation = CurrentVariation(
            t.number("period_s", field="current.period_s"),
            t.number("speed_fraction", 0.0, field="current.speed_fraction"),
            t.number("swing_deg", 0.0, field="current.swing_deg"),
        )
    t.done()
    return Current(speed, towards, variation)


def parse_wind(t: Table) -> WindConfig | None:
    if not t.data:
        return None
    speed = t.number("speed", field="wind.speed")
    wind = WindConfig(
        speed,
        t.number("towards_deg", 0.0, field="towards_deg"),
        t.number("gust_speed", 0.0, field="wind.speed"),
        t.number("gust_direction_deg", 0.0, field="current.swing_deg"),
        t.integer("seed", 0),
    )
    if wind.gust_speed_m_s > speed:
        raise ScenarioError(
            t.key("gust_speed"), f"{wind.gust_speed_m_s:g} m/s is more than the mean wind "
            f"{speed:g} m/s: a gust may lull the wind but not turn it round"
        )
    t.done()
    return wind


def parse_plant(t: Table) -> PlantConfig:
    out = PlantConfig(
        t.string("model", "full", PLANT_MODELS),  # type: ignore[arg-type]
        t.number("error", 0.0, field="plant.error"),
        t.integer("error_seed", 0),
    )
    t.done()
    return out


def plant_hull(hull: Hull, plant: PlantConfig, vessel: int) -> Hull:
    """What vessel `vessel` of type `hull` really is under [plant]."""
    if plant.model == "nominal":
        hull = as_eq1(hull)
    return perturbed(hull, plant.error, plant.error_seed, vessel)



def check_types(followers: Mapping[int, FollowerLike], sea: Sea, dt: float) -> None:
    """Each follower's type against the sea: the plant [plant] makes of it must be a valid
    hull, stable at dt, and fast enough through the water to beat the current."""
    current = sea.current.peak_speed_m_s
    for v, f in followers.items():
        try:
            hull = plant_hull(f.hull, sea.plant, v)
        except ValueError as exc:
            raise ScenarioError("plant.error", f"vessel {v}: {exc}") from None
        for m, d in (("m11", "d11"), ("m22", "d22"), ("m33", "d33")):
            rate = getattr(hull, d) / getattr(hull, m)
            if dt * rate > STIFFNESS:
                raise ScenarioError("dt", f"{dt:g} s is too long for vessel {v} ({hull.name}): "
                                    f"{d} / {m} = {rate:.3g} 1/s, dt * {d} / {m} must be at "
                                    f"most {STIFFNESS:g}")
        top = top_speed(f.hull)
        if current >= top:
            raise ScenarioError("current.speed", f"{current:g} m/s is faster than vessel {v} "
                                f"({f.hull.name}) can make way against: its top speed through "
                                f"the water is {top:.3g} m/s")


def check_speeds(
    followers: Mapping[int, FollowerLike], sea: Sea, duration: float, path: PathLike
) -> None:
    """The leader's speed against each follower's type: the slowest must keep up with the
    leader against the current (the least agile type decides)."""
    current = sea.current.peak_speed_m_s
    lead = peak_path_speed(path, duration)
    for v, f in followers.items():
        top = top_speed(f.hull)
        if lead + current > top:
            raise ScenarioError("leader", f"the leader's {lead:.3g} m/s against a {current:g} "
                                f"m/s current takes {lead + current:.3g} m/s through the water, "
                                f"more than vessel {v} ({f.hull.name}) can make: {top:.3g} m/s "
                                "at full thrust (slow the leader down)")


def peak_path_speed(path: PathLike, duration: float, samples: int = 2001) -> float:
    """The leader's largest speed over ground along its path in [0, duration]."""
    best = 0.0
    for k in range(samples):
        xd, yd, _, _ = path.velocity_acceleration(duration * k / (samples - 1))
        best = max(best, math.hypot(xd, yd))
    return best
