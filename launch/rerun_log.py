"""Everything Flotilla shows in Rerun: one logger fed with state messages, live or from a file.

Entities (2D, metres, the inertial frame):
    map/reference          the leader's reference path (static)
    map/vessels/<id>       hull-shaped marker at the vessel's pose, pointing along its heading
    map/trails/<id>        the path so far
    map/slots              desired formation slots around the leader
    map/formation          the formation polygon (followers in slot order)
    map/graph              communication graph: arrows neighbour -> follower
    errors/position/<i>_from_<j>   |(q~_ij)_xy| (m), and errors/heading/... (rad): Fig. 3
    vessels/<id>/z         z1, z2, z3;  vessels/<id>/s;  vessels/<id>/tau  tau1, tau2
    vessels/<id>/law       0 sliding, 1 hybrid, 2 hold
    links/<i>_from_<j>/age_ms      realtime: age of the neighbour message a follower used
    vessels/<id>/deadline_misses   realtime: deadline misses so far
Timelines: `sim_time` (s) and `step`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from common.config import Scenario
from common.graph import LEADER
from common.messages import StateMessage
from common.model import Vec3
from common.simulation import LeaderStepper
from launch.palette import vessel_colour

APP_ID = "flotilla"
LAW_CODES = {"sliding": 0.0, "hybrid": 1.0, "hold": 2.0, "down": 3.0, "late": 4.0}
# Hull outline in the body frame (bow along +x), metres: about a fifth of the paper's 6 m square.
HULL = ((0.7, 0.0), (0.35, 0.3), (-0.55, 0.3), (-0.55, -0.3), (0.35, -0.3), (0.7, 0.0))
TRAIL_EVERY = 10  # steps between trail updates
SHAPE_EVERY = 10  # steps between formation polygon / graph updates
KEEP_STEPS = 64  # steps of poses kept for pairing the ends of an edge


def edge_path(follower: int, neighbour: int) -> str:
    """An edge's entity path part: `4_from_2` (Rerun escapes "<" in paths; the label keeps it)."""
    return f"{follower}_from_{neighbour}"


def rgb(vessel: int) -> tuple[int, int, int]:
    h = vessel_colour(vessel).lstrip("#")
    return (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))


def hull(pose: Vec3) -> list[tuple[float, float]]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return [(pose[0] + c * x - s * y, pose[1] + s * x + c * y) for x, y in HULL]


def blueprint(scenario: Scenario) -> rrb.Blueprint:
    """The map large on the left, the error plots and per-vessel series beside it."""
    whole_run = rrb.VisibleTimeRange(
        "sim_time", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )

    def series(origin: str, name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=whole_run)

    per_vessel = rrb.Tabs(
        *[series(f"/vessels/{v}", f"vessel {v}") for v in scenario.formation.followers],
        series("/links", "link age (ms)"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            # origin "/" so that the y-up transform logged on /map applies (2D views draw y down)
            rrb.Spatial2DView(origin="/", contents="/map/**", name="Map (m)"),
            rrb.Vertical(
                series("/errors/position", "position error |q~_ij| (m)"),
                series("/errors/heading", "heading error (rad)"),
                per_vessel,
                row_shares=[2, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
    )


@dataclass
class _Series:
    """Rows of one entity waiting to be sent as columns: steps, times, values."""

    steps: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    values: list[object] = field(default_factory=list)

    def add(self, step: int, t: float, value: object) -> None:
        self.steps.append(step)
        self.times.append(t)
        self.values.append(value)

    def take(self) -> tuple[list[rr.TimeColumn], list[object]]:
        # numpy timedelta64 is converted in one go; a list of floats goes element by element
        nanos = (np.array(self.times) * 1e9).round().astype("timedelta64[ns]")
        index = [
            rr.TimeColumn("step", sequence=np.array(self.steps, dtype=np.int64)),
            rr.TimeColumn("sim_time", duration=nanos),
        ]
        values = self.values
        self.steps, self.times, self.values = [], [], []
        return index, values


@dataclass
class FleetLogger:
    """Logs a scenario's fleet to one Rerun recording stream.

    Messages are buffered and sent as columns (`send_columns`) on flush(): one `rr.log` per
    value costs 0.1-0.5 ms in the Python SDK, too slow to keep up with a fleet at 100 Hz.
    """

    scenario: Scenario
    rec: rr.RecordingStream
    poses: dict[int, dict[int, Vec3]] = field(default_factory=dict)
    trails: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    logged: dict[int, int] = field(default_factory=dict)
    series: dict[str, _Series] = field(default_factory=dict)
    last_complete: int | None = None

    def static(self) -> None:
        sc, rec = self.scenario, self.rec
        # The inertial frame has y up; Rerun's 2D views draw y down: mirror the map's display.
        rec.log("map", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        leader = LeaderStepper(sc)
        theta, path = sc.leader.theta0, []
        for k in range(sc.steps + 1):
            path.append(leader.message(k, theta).pose[:2])
            if k < sc.steps:
                theta = leader.next_heading(k, theta)
        rec.log(
            "map/reference",
            rr.LineStrips2D(
                [path], colors=[(150, 150, 150)], radii=0.02, labels=["leader reference"]
            ),
            static=True,
        )
        for v in sc.formation.vessels:
            label = "leader" if v == LEADER else str(v)
            rec.log(
                f"map/vessels/{v}",
                rr.LineStrips2D.from_fields(
                    colors=[rgb(v)], radii=0.04, labels=[label], show_labels=True
                ),
                static=True,
            )
            rec.log(
                f"map/trails/{v}",
                rr.LineStrips2D.from_fields(colors=[rgb(v)], radii=0.015),
                static=True,
            )
        for e in sc.formation.edges:
            for kind in ("position", "heading"):
                rec.log(
                    f"errors/{kind}/{edge_path(e.follower, e.neighbour)}",
                    rr.SeriesLines(colors=[rgb(e.follower)], names=[e.name]),
                    static=True,
                )
            rec.log(
                f"links/{edge_path(e.follower, e.neighbour)}/age_ms",
                rr.SeriesLines(names=[e.name]),
                static=True,
            )
        for v in sc.formation.followers:
            rec.log(f"vessels/{v}/z", rr.SeriesLines(names=["z1", "z2", "z3"]), static=True)
            rec.log(f"vessels/{v}/tau", rr.SeriesLines(names=["tau1", "tau2"]), static=True)
            rec.log(f"vessels/{v}/s", rr.SeriesLines(names=["s"]), static=True)
            rec.log(
                f"vessels/{v}/law",
                rr.SeriesPoints(names=["law (0 sliding, 1 hybrid, 2 hold, 3 down, 4 late)"]),
                static=True,
            )

    def _add(self, entity: str, m: StateMessage, value: object) -> None:
        self.series.setdefault(entity, _Series()).add(m.step, m.t, value)

    def log(self, m: StateMessage) -> None:
        v = m.vessel
        self._add(f"map/vessels/{v}", m, hull(m.pose))
        trail = self.trails.setdefault(v, [])
        if m.step % TRAIL_EVERY == 0 or not trail:
            trail.append(m.pose[:2])
        d = m.diagnostics
        if d is not None:
            self._add(f"vessels/{v}/z", m, (d.z1, d.z2, d.z3))
            self._add(f"vessels/{v}/tau", m, (d.tau1, d.tau2))
            self._add(f"vessels/{v}/s", m, d.s)
            self._add(f"vessels/{v}/law", m, LAW_CODES.get(d.law, -1.0))
        if m.runtime is not None:
            self._add(f"vessels/{v}/deadline_misses", m, float(m.runtime.deadline_misses))
            for j, age in m.runtime.link_ages:
                self._add(f"links/{edge_path(v, j)}/age_ms", m, age * 1000.0)
        self.logged[v] = self.logged.get(v, 0) + 1
        at = self.poses.setdefault(m.step, {})
        at[v] = m.pose
        for e in self.scenario.formation.edges:
            if v in (e.follower, e.neighbour) and e.follower in at and e.neighbour in at:
                a, b = at[e.follower], at[e.neighbour]
                dx, dy = a[0] - b[0] - e.offset[0], a[1] - b[1] - e.offset[1]
                path = edge_path(e.follower, e.neighbour)
                self._add(f"errors/position/{path}", m, math.hypot(dx, dy))
                self._add(f"errors/heading/{path}", m, a[2] - b[2])
        if len(at) == len(self.scenario.formation.vessels):
            self.last_complete = m.step
        for old in [k for k in self.poses if k < m.step - KEEP_STEPS]:
            del self.poses[old]

    def flush(self) -> None:
        """Send everything buffered since the last flush."""
        rec = self.rec
        for entity, series in self.series.items():
            if not series.steps:
                continue
            index, values = series.take()
            if entity.startswith("map/vessels/"):
                rec.send_columns(entity, index, rr.LineStrips2D.columns(strips=np.array(values)))
            else:
                rec.send_columns(entity, index, rr.Scalars.columns(scalars=np.array(values)))
        for v, trail in self.trails.items():
            rec.log(f"map/trails/{v}", rr.LineStrips2D([trail]), static=True)
        if self.last_complete is not None and self.last_complete in self.poses:
            self._shape(self.last_complete, self.poses[self.last_complete])

    def _shape(self, step: int, at: dict[int, Vec3]) -> None:
        sc, rec = self.scenario, self.rec
        rec.set_time("step", sequence=step)
        rec.set_time("sim_time", duration=step * sc.dt)
        lx, ly = at[LEADER][0], at[LEADER][1]
        slots = [(lx + s[0], ly + s[1]) for v, s in sc.formation.slots.items() if v != LEADER]
        rec.log("map/slots", rr.Points2D(slots, radii=0.12, colors=[(120, 120, 120)]))
        ring = sorted(
            sc.formation.followers,
            key=lambda v: math.atan2(sc.formation.slots[v][1], sc.formation.slots[v][0]),
        )
        polygon = [at[v][:2] for v in ring]
        rec.log(
            "map/formation",
            rr.LineStrips2D([[*polygon, polygon[0]]], radii=0.02, colors=[(90, 90, 200)]),
        )
        origins = [at[e.neighbour][:2] for e in sc.formation.edges]
        vectors = [
            (at[e.follower][0] - at[e.neighbour][0], at[e.follower][1] - at[e.neighbour][1])
            for e in sc.formation.edges
        ]
        rec.log(
            "map/graph",
            rr.Arrows2D(origins=origins, vectors=vectors, radii=0.015, colors=[(200, 200, 200)]),
        )


def recording(scenario: Scenario, recording_id: str | None = None) -> rr.RecordingStream:
    return rr.RecordingStream(APP_ID, recording_id=recording_id)


def write_recording(scenario: Scenario, rows: Iterable[StateMessage], path: Path) -> dict[int, int]:
    """A whole run, from its messages, to `path` (what `flotilla simulate` records)."""
    rec = recording(scenario)
    rec.save(path, default_blueprint=blueprint(scenario))
    logger = FleetLogger(scenario, rec)
    logger.static()
    for m in sorted(rows, key=lambda m: (m.step, m.vessel)):
        logger.log(m)
        if m.step % SHAPE_EVERY == 0 and logger.last_complete == m.step:
            logger._shape(m.step, logger.poses[m.step])
    logger.flush()
    rec.flush()
    rec.disconnect()
    return logger.logged
