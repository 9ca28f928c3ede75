"""Everything Flotilla shows in Rerun: one logger, fed with records (common.results.record) of a run
as it goes (the observer process) or a block at a time from `flotilla simulate`.

Entities (2D, metres, the inertial frame):
    map/reference          the leader's reference path (static)
    map/vessels/<id>       the hull's outline at the vessel's pose, to the scale of its type
                           (length and beam), labelled with its id and type
    map/trails/<id>        the path so far: a segment every TRAIL_EVERY steps, shown from the
                           start of the run up to the time cursor (the blueprint's visible time
                           range for these entities), so no row repeats an earlier one
    map/slots              desired formation slots around the leader  (every SHAPE_EVERY steps
    map/formation          the formation polygon (followers in slot order)   at which every
    map/graph              communication graph: arrows neighbour -> follower  vessel is known)
    map/current, map/wind  the current (CURRENT_ARROW_S of drift) and the mean wind
                           (WIND_ARROW_S of it) as arrows from the leader, every SHAPE_EVERY steps
    sea/current            the true current, x and y (m/s), every SHAPE_EVERY steps
    sea/estimate/<id>      each follower's estimate of it (m/s): beside the truth
    vessels/<id>/crab      the heading offset it holds from its neighbours' (rad)
    errors/position/<i>_from_<j>   |(q~_ij)_xy| (m), and errors/heading/... (rad): Fig. 3
    vessels/<id>/z         z1, z2, z3;  vessels/<id>/s;  vessels/<id>/tau  tau1, tau2
    vessels/<id>/law       0 sliding, 1 hybrid, 2 hold, 3 down, 4 late
    links/<i>_from_<j>/age_ms      realtime: age of the neighbour message a follower used
    vessels/<id>/deadline_misses   realtime: deadline misses so far, every MISSES_EVERY steps
                                   and at each step it changed
    vessels/<id>/send_hz           realtime: the rate the vessel sends its state at (Hz,
                                   common.link.send_rate), every MISSES_EVERY steps and at
                                   each step it changed
    links/<i>_from_<j>/kbit_s      realtime: what the sender j puts on that link (kbit/s on the
                                   air), at j's send_hz rows: send_hz x 8/1000 x
                                   common.link.send_rate.on_air_bytes(), an estimate from the
                                   compact message's size plus a per-datagram overhead (IP, UDP,
                                   QUIC, Zenoh), not a measurement
    proximity/min_distance  the distance of the fleet's closest pair of hulls (m; the virtual
                            leader is none), every step at which
                            every vessel is known (common.results.proximity.fleet_minimum)
    proximity/safety_distance      the scenario's safety distance: two rows, first and last step
    map/too_close          a red segment joining the closest pair at each step it is closer
                           than the safety distance, cleared at the first step it is not
    map/obstacles          the charted obstacles: filled circles, labelled (static)
  in a commanded run (observer.mission_view):
    mission/commands       each operator's command at its step, as the summary lists it
    map/plan               the leader's planned path ahead, at the start and at each command
  where the safety filter is on (common.safety.filter), from its diagnostics and the poses:
    map/sensing            each follower's sensing range, a circle about it, every step at
                           which every vessel is known
    map/contacts           a thin line joining each two vessels within the sensing range, and
                           each follower to the edge of each obstacle within it, every
                           SHAPE_EVERY steps at which every vessel is known
    map/constraints/active, .../fallback   a line from a follower to the contact whose
                           constraint binds (its vessel's position, the obstacle's edge), at
                           each step its filter is active (fallback: its program had no
                           solution) for a contact, cleared at the first step none is
    vessels/<id>/safety    the filter's change to each input, safety_tau1 and safety_tau2
Timelines: `sim_time` (s) and `step`.

How it is written. Rerun costs about 1.2 KB and 80 us of CPU per chunk (one entity's rows sent
at once: some 40 us to take it in, as much again to write it), whatever its size, so rows are
buffered per stream and sent in chunks spanning simulated time: FILE_CHUNK_S for the file (about
28 B per scalar row); for a live viewer, on a stream of its own, LIVE_CHUNK_S for the map and
LIVE_SERIES_CHUNK_S for the time series.
Entities of one kind whose rows share their steps go to Rerun as one Arrow record batch, built
here from numpy and cut into chunks by Rerun: one call for a kind, not one per entity. Nothing
is ever re-logged, so a recording grows linearly with the run.
"""

from __future__ import annotations

import sys
import threading
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import Chunk

from flotilla.agents import atomic_file
from flotilla.common.formation.graph import LEADER
from flotilla.common.link.send_rate import on_air_bytes
from flotilla.common.results.interventions import CONTACT, IDENTS, STATUS
from flotilla.common.results.metrics import edge_errors
from flotilla.common.results.palette import vessel_colour
from flotilla.common.results.proximity import fleet_minimum, pairs_within
from flotilla.common.results.record import DIAGNOSTICS, NO_LAW, RunRecord
from flotilla.common.safety.filter import FALLBACK, NO_CONTACT, PASS
from flotilla.common.safety.sensing import OBSTACLE
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.vessels import LeaderStepper

APP_ID = "flotilla"
# Hull outline in the body frame (bow along +x), per unit of length and of beam: scaled to each
# vessel's type (common.plant.hull.Hull length_m, beam_m)
HULL = np.array([(0.56, 0.0), (0.28, 0.5), (-0.44, 0.5), (-0.44, -0.5), (0.28, -0.5), (0.56, 0.0)])
CURRENT_ARROW_S = 10.0  # the current's arrow: how far it carries the water in this time
WIND_ARROW_S = 0.5  # the wind's arrow: how far the air moves in this time
TRAIL_EVERY = 10  # steps between trail points
SHAPE_EVERY = 10  # steps between formation polygon / graph rows
MISSES_EVERY = 10  # steps between deadline-miss (and send-rate) rows, besides the steps it changes
# a link's kbit/s on the air per message a second: the compact message and a datagram's headers
KBIT_S_PER_HZ = on_air_bytes() * 8 / 1000
KEEP_STEPS = 256  # steps an incomplete step is kept waiting for the ends of its edges
# simulated seconds per chunk in the file: some 12 entities a vessel at 100 steps a second make
# a chunk per 40 messages at 5 s, 2 us of each message's CPU; at 20 s, 0.5 us, for some 0.6 MB
# a vessel of rows held (docs/viewing.md)
FILE_CHUNK_S = 20.0
# ... and to a live viewer: the map at 0.2 s, the time series (four fifths of the entities)
# at 1 s, as every chunk costs some 50 us of CPU
LIVE_CHUNK_S = 0.2
LIVE_SERIES_CHUNK_S = 1.0
MAP_KINDS = frozenset({"hull", "trail", "slots", "formation", "graph", "too_close", "sensing",
                       "contacts", "constrained", "fallback"})
# rows buffered per stream before they are sent whatever their span (some 60 MB): a chunk of
# FILE_CHUNK_S holds 2,000 steps of every vessel
MAX_ROWS = 2 << 20
LIVE_FLUSH_TIMEOUT_S = 2.0  # a live viewer's time to take the last of the stream
# a live viewer's time to take the connection and the blueprint: Rerun's set_sinks can block
# until a viewer that accepted the connection reads (rerun-io/rerun#12620)
LIVE_CONNECT_TIMEOUT_S = 5.0
LAW_LABEL = "law (0 sliding, 1 hybrid, 2 hold, 3 down, 4 late)"
TOO_CLOSE_PATH = "map/too_close"
TOO_CLOSE_RGB = (255, 26, 26)  # brighter than any vessel's red, as in paths.png
# the safety filter's: obstacles in paths.png's slate, translucent; the lines above the hulls
# (30) where the filter binds, amber, fallback magenta; the sensing ranges and contacts thin,
# under them
OBSTACLE_RGBA = (159, 176, 191, 200)
CONTACT_RGBA = (120, 120, 120, 140)
CONSTRAINED_RGB = (255, 160, 0)
FALLBACK_RGB = (220, 0, 220)
SENSING_ALPHA = 110
# the entities whose rows hold any number of segments (Stream rows of _Segments)
SEGMENT_PATHS = {"contacts": "map/contacts", "constrained": "map/constraints/active",
                 "fallback": "map/constraints/fallback"}
_SAFETY = DIAGNOSTICS.index("safety_tau1")  # safety_tau1, safety_tau2; then STATUS, CONTACT


def edge_path(follower: int, neighbour: int) -> str:
    """An edge's entity path part: `4_from_2` (Rerun escapes "<" in paths; the label keeps it)."""
    return f"{follower}_from_{neighbour}"


def rgb(vessel: int) -> tuple[int, int, int]:
    h = vessel_colour(vessel).lstrip("#")
    return (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))


def hulls(pose: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(n, 3) poses, (n, 2) hull lengths and beams -> (n, 6, 2) outlines, inertial frame."""
    c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
    x, y = HULL[None, :, 0] * size[:, 0:1], HULL[None, :, 1] * size[:, 1:2]
    out = np.empty((len(pose), len(HULL), 2), dtype=np.float32)
    out[:, :, 0] = pose[:, 0:1] + c * x - s * y
    out[:, :, 1] = pose[:, 1:2] + s * x + c * y
    return out


def _up_to_cursor(timeline: str) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        timeline,
        start=rrb.TimeRangeBoundary.infinite(),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def blueprint(scenario: Scenario) -> rrb.Blueprint:
    """The map large on the left, the error plots and per-vessel series beside it; beside the
    vessels' tabs the links' (realtime): their ages, what they carry, the send rates."""
    whole_run = rrb.VisibleTimeRange(
        "sim_time", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )

    def series(origin: str, name: str, contents: Sequence[str] = ("$origin/**",)
               ) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name, contents=list(contents),
                                  time_ranges=whole_run)

    fm = scenario.formation
    links = [edge_path(e.follower, e.neighbour) for e in fm.edges]
    per_vessel = rrb.Tabs(
        # a vessel's send rate (some 100 Hz) has a tab of its own, off its controller's scale
        *[series(f"/vessels/{v}", f"vessel {v}", ("+ $origin/**", "- $origin/send_hz"))
          for v in fm.followers],
        series("/links", "link age (ms)", [f"+ /links/{p}/age_ms" for p in links]),
        series("/links", "link on air (kbit/s)", [f"+ /links/{p}/kbit_s" for p in links]),
        series("/vessels", "send rate (Hz)", [f"+ /vessels/{v}/send_hz" for v in fm.vessels]),
        # the operator's commands (observer.mission_view), empty in a run without any
        rrb.TextLogView(origin="/mission", name="commands"),
    )
    # a trail's rows are its segments: the map shows them all up to the cursor
    trails = rrb.VisibleTimeRanges([_up_to_cursor("sim_time"), _up_to_cursor("step")])
    return rrb.Blueprint(
        rrb.Horizontal(
            # origin "/" so that the y-up transform logged on /map applies (2D views draw y down)
            rrb.Spatial2DView(
                origin="/",
                contents="/map/**",
                name="Map (m)",
                overrides={f"/map/trails/{v}": trails for v in scenario.formation.vessels},
            ),
            rrb.Vertical(
                series("/errors/position", "position error |q~_ij| (m)"),
                series("/errors/heading", "heading error (rad)"),
                series("/proximity", "closest pair distance (m)"),
                series("/sea", "current: true and estimated (m/s)"),
                per_vessel,
                row_shares=[2, 1, 1, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
    )


@dataclass(frozen=True)
class _Component:
    """A Rerun component as its Arrow column: field name, metadata and type, taken from
    Rerun's own encoding of a sample, so that columns built here from numpy match it."""

    name: str
    metadata: dict[str, str]
    type: pa.DataType
    # numpy values of n rows -> the array nested as `type` is (a leading axis per list level)
    shape: Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class _Kind:
    """Entities logged alike: their paths, and the components of their rows' values."""

    paths: tuple[str, ...]
    components: tuple[_Component, ...]

    @cached_property
    def fields(self) -> tuple[tuple[pa.Field, ...], ...]:
        """[component][entity]: the Arrow field of that entity's column of that component."""
        return tuple(
            tuple(
                pa.field(
                    f"/{path}:{comp.name}",
                    comp.type,
                    metadata={**comp.metadata, "rerun:entity_path": "/" + path},
                )
                for path in self.paths
            )
            for comp in self.components
        )


def _components(
    sample: Any, shapes: dict[str, Callable[[np.ndarray], np.ndarray]]
) -> tuple[_Component, ...]:
    """The components of Rerun's columns `sample`, each with the shape of its values, by
    component name (Rerun lists an archetype's columns in an order of its own)."""
    out = []
    for col in sample:
        d = col.component_descriptor()
        shape = shapes[d.component]
        meta = {"rerun:kind": "data", "rerun:component": d.component}
        if d.archetype:
            meta["rerun:archetype"] = d.archetype
        if d.component_type:
            meta["rerun:component_type"] = d.component_type
        out.append(_Component(d.component, meta, col.as_arrow_array().type, shape))
    return tuple(out)


def _nested(t: pa.DataType, v: np.ndarray) -> pa.Array:
    """`v` (n, ...) as an n-row Arrow array of type `t` (lists of lists of ... numbers)."""
    if pa.types.is_list(t):
        n, k = v.shape[0], v.shape[1]
        inner = _nested(t.value_type, v.reshape(n * k, *v.shape[2:]))
        offsets = pa.array(np.arange(0, n * k + 1, k, dtype=np.int32))
        return pa.ListArray.from_arrays(offsets, inner, type=t)
    if pa.types.is_fixed_size_list(t):
        inner = _nested(t.value_type, v.reshape(-1, *v.shape[2:]))
        return pa.FixedSizeListArray.from_arrays(inner, type=t)
    return pa.array(v, type=t)


def _one_strip(v: np.ndarray) -> np.ndarray:
    return v[:, None]  # a row is a list of strips: here one


def _as_is(v: np.ndarray) -> np.ndarray:
    return v


def _one_value(v: np.ndarray) -> np.ndarray:
    return v.reshape(len(v), -1)  # a row is a list of scalars: one, or the row's vector


def _kinds_of_component() -> dict[str, tuple[_Component, ...]]:
    xy = np.zeros((2, 2), dtype=np.float32)
    return {
        "strips": _components(
            rr.LineStrips2D.columns(strips=xy[None]), {"LineStrips2D:strips": _one_strip}
        ),
        "scalars": _components(
            rr.Scalars.columns(scalars=np.zeros(1)), {"Scalars:scalars": _one_value}
        ),
        "points": _components(rr.Points2D.columns(positions=xy), {"Points2D:positions": _as_is}),
        "ellipses": _components(
            rr.Ellipses2D.columns(centers=xy), {"Ellipses2D:centers": _as_is}
        ),
        # a row's values: (arrows, origin or vector, xy)
        "arrows": _components(
            rr.Arrows2D.columns(origins=xy, vectors=xy),
            {"Arrows2D:origins": lambda v: v[:, :, 0], "Arrows2D:vectors": lambda v: v[:, :, 1]},
        ),
    }


@dataclass
class _Rows:
    """Rows of one kind, any entities, in the order given: entity index, step, value. (A row's
    sim_time is step * dt, as every run mode stamps its messages.)"""

    entity: list[np.ndarray] = field(default_factory=list)
    step: list[np.ndarray] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)
    first: int = 1 << 62  # the oldest step of these rows


@dataclass
class _Segments:
    """Rows of one entity that hold any number of line segments each (SEGMENT_PATHS), in the
    order given: step, segments per row, and the rows' segments (n, 2, 2) one after another."""

    step: list[np.ndarray] = field(default_factory=list)
    count: list[np.ndarray] = field(default_factory=list)
    segments: list[np.ndarray] = field(default_factory=list)
    first: int = 1 << 62

    @property
    def size(self) -> int:
        return sum(len(s) for s in self.step)


@dataclass
class Stream:
    """One Rerun recording stream (a file, or a live viewer), and the steps its chunks span:
    of the map's entities, and of the time series."""

    rec: rr.RecordingStream
    map_steps: int
    series_steps: int
    rows: dict[str, _Rows | _Segments] = field(default_factory=dict)
    newest: int = -1  # the newest step seen
    buffered: int = 0  # rows

    def due(self) -> list[str]:
        """The kinds whose rows span their chunk (all of them when too many are buffered)."""
        if self.buffered >= MAX_ROWS:
            return list(self.rows)
        return [
            kind
            for kind, rows in self.rows.items()
            if self.newest - rows.first + 1
            >= (self.map_steps if kind in MAP_KINDS else self.series_steps)
        ]


class FleetLogger:
    """Logs a scenario's fleet, from records of its messages, to one or more streams.

    log() takes any record: a block of whole steps (simulate) or whatever messages have
    arrived (the observer, any order, any gaps). Each vessel's own entities are logged from its
    messages alone; an edge's errors once both its ends of a step are known (an incomplete step
    waits up to KEEP_STEPS); the formation shapes at steps where every vessel is known.
    """

    def __init__(self, scenario: Scenario, streams: Sequence[Stream]) -> None:
        self.scenario = sc = scenario
        self.streams = list(streams)
        self.path: Path | None = None  # the file the first stream writes, if it writes one
        # live streams whose viewer never took the connection: kept, never logged to, as
        # dropping one would block until that viewer reads
        self.abandoned: list[rr.RecordingStream] = []
        fm = sc.formation
        self.vessels = tuple(sorted(fm.vessels))
        nv = len(self.vessels)
        col = {v: i for i, v in enumerate(self.vessels)}
        followers = fm.followers
        edges = fm.edges
        self.edge_ends = (
            np.array([col[e.follower] for e in edges], dtype=np.int64),
            np.array([col[e.neighbour] for e in edges], dtype=np.int64),
        )
        self.edge_offsets = np.array([e.offset for e in edges], dtype=float).reshape(-1, 3)
        # each vessel column's out-edges (the edges it is the neighbour of): the edges in
        # order of their neighbour's column, the first of each column's, and their count
        senders = self.edge_ends[1]
        self.out_edges = np.argsort(senders, kind="stable")
        self.out_count = np.bincount(senders, minlength=nv)
        self.out_first = np.cumsum(self.out_count) - self.out_count
        # per vessel column: its index among the followers (-1 for the leader)
        self.follower_index = np.full(nv, -1, dtype=np.int64)
        for i, v in enumerate(followers):
            self.follower_index[col[v]] = i
        epaths = [edge_path(e.follower, e.neighbour) for e in edges]
        ring = sorted(followers, key=lambda v: np.arctan2(fm.slots[v][1], fm.slots[v][0]))
        self.ring = np.array([col[v] for v in [*ring, ring[0]]], dtype=np.int64)
        self.slots = np.array([fm.slots[v] for v in followers], dtype=float).reshape(-1, 2)
        self.schedule = None if sc.schedule.static else sc.schedule
        c = _kinds_of_component()
        strips, scalars = c["strips"], c["scalars"]
        self.kinds = {
            "hull": _Kind(tuple(f"map/vessels/{v}" for v in self.vessels), strips),
            "trail": _Kind(tuple(f"map/trails/{v}" for v in self.vessels), strips),
            "z": _Kind(tuple(f"vessels/{v}/z" for v in followers), scalars),
            "tau": _Kind(tuple(f"vessels/{v}/tau" for v in followers), scalars),
            "s": _Kind(tuple(f"vessels/{v}/s" for v in followers), scalars),
            "law": _Kind(tuple(f"vessels/{v}/law" for v in followers), scalars),
            "crab": _Kind(tuple(f"vessels/{v}/crab" for v in followers), scalars),
            "estimate": _Kind(tuple(f"sea/estimate/{v}" for v in followers), scalars),
            "current": _Kind(("sea/current",), scalars),
            "sea": _Kind(("map/current", "map/wind"), c["arrows"]),
            "position": _Kind(tuple(f"errors/position/{p}" for p in epaths), scalars),
            "heading": _Kind(tuple(f"errors/heading/{p}" for p in epaths), scalars),
            "age": _Kind(tuple(f"links/{p}/age_ms" for p in epaths), scalars),
            "misses": _Kind(tuple(f"vessels/{v}/deadline_misses" for v in self.vessels), scalars),
            "send_hz": _Kind(tuple(f"vessels/{v}/send_hz" for v in self.vessels), scalars),
            "kbit_s": _Kind(tuple(f"links/{p}/kbit_s" for p in epaths), scalars),
            "slots": _Kind(("map/slots",), c["points"]),
            "formation": _Kind(("map/formation",), strips),
            "graph": _Kind(("map/graph",), c["arrows"]),
            "proximity": _Kind(("proximity/min_distance",), scalars),
            "too_close": _Kind((TOO_CLOSE_PATH,), strips),
            "safety": _Kind(tuple(f"vessels/{v}/safety" for v in followers), scalars),
            "sensing": _Kind(("map/sensing",), c["ellipses"]),
        }
        safety = sc.safety
        self.filter_on = safety.filter.on
        self.sensing_range = safety.sensing.range_m
        self.followers = np.array([col[v] for v in followers], dtype=np.int64)
        # vessel id -> its column (-1: none of the fleet's), for the filter's contacts
        self.hull_columns = np.array([i for i, v in enumerate(self.vessels) if v != 0])
        self.column_of = np.full(max(self.vessels) + 1, -1, dtype=np.int64)
        self.column_of[list(self.vessels)] = np.arange(nv)
        self.obstacles = np.array([(o.x, o.y, o.radius_m) for o in safety.obstacles],
                                  dtype=float).reshape(-1, 3)
        # whether the last step checked showed the constraints' lines, per kind
        self._shown = {"constrained": False, "fallback": False}
        self.safety_distance = sc.safety.safety_distance_m
        # the newest step checked for the closest pair, and whether it was too close
        self._proximity_step = -1
        self._too_close = False
        self.logged = np.zeros(nv, dtype=np.int64)
        self._trail_step = np.full(nv, -1, dtype=np.int64)
        self._trail_xy = np.full((nv, 2), np.nan)
        self._misses = np.full(nv, -1, dtype=np.int64)
        self._send_hz = np.full(nv, np.nan)  # each vessel's last send rate logged
        self._pending = _Pending.empty(nv, len(edges))
        # a virtual leader is drawn as the [model] vessel; a real one as its own type
        hull = {v: sc.model_vessel if v == LEADER and sc.leader.vessel is None else sc.hull_of(v)
                for v in self.vessels}
        self.hull_size = np.array([(hull[v].length_m, hull[v].beam_m) for v in self.vessels])
        self.type_names = {v: hull[v].name for v in self.vessels}

    def logged_by_vessel(self) -> dict[int, int]:
        """Messages logged per vessel (rows of map/vessels/<id>), vessels seen only."""
        return {v: int(n) for v, n in zip(self.vessels, self.logged, strict=True) if n}

    # --- static -------------------------------------------------------------------------------

    def static(self) -> None:
        for stream in self.streams:
            self._static(stream.rec)

    def _static(self, rec: rr.RecordingStream) -> None:
        sc = self.scenario
        # The inertial frame has y up; Rerun's 2D views draw y down: mirror the map's display.
        rec.log("map", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        rec.log(
            "map/reference",
            rr.LineStrips2D(
                [reference_path(sc)],
                colors=[(150, 150, 150)],
                radii=0.02,
                labels=["leader reference"],
            ),
            static=True,
        )
        for v in sc.formation.vessels:
            label = "leader" if v == LEADER else f"{v} {self.type_names[v]}"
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
        rec.log(
            "map/slots", rr.Points2D.from_fields(radii=0.12, colors=[(120, 120, 120)]), static=True
        )
        rec.log(
            "map/formation",
            rr.LineStrips2D.from_fields(radii=0.02, colors=[(90, 90, 200)]),
            static=True,
        )
        rec.log(
            "map/graph", rr.Arrows2D.from_fields(radii=0.015, colors=[(200, 200, 200)]), static=True
        )
        for e in sc.formation.edges:
            for kind in ("position", "heading"):
                rec.log(
                    f"errors/{kind}/{edge_path(e.follower, e.neighbour)}",
                    rr.SeriesLines(colors=[rgb(e.follower)], names=[e.name]),
                    static=True,
                )
            for series in ("age_ms", "kbit_s"):
                rec.log(
                    f"links/{edge_path(e.follower, e.neighbour)}/{series}",
                    rr.SeriesLines(names=[e.name]),
                    static=True,
                )
        for v in sc.formation.vessels:
            rec.log(
                f"vessels/{v}/send_hz",
                rr.SeriesLines(colors=[rgb(v)], names=[f"{v}: send rate (Hz)"]),
                static=True,
            )
        safety = sc.safety.safety_distance_m
        rec.log(
            "proximity/min_distance",
            rr.SeriesLines(colors=[(40, 40, 40)], names=["closest pair"]),
            static=True,
        )
        rec.log(
            "proximity/safety_distance",
            rr.SeriesLines(colors=[TOO_CLOSE_RGB], names=[f"safety distance {safety:g} m"]),
            static=True,
        )
        ends = [0, sc.steps]
        rr.send_columns(
            "proximity/safety_distance",
            indexes=time_columns(np.array(ends), sc.dt),
            columns=rr.Scalars.columns(scalars=[safety, safety]),
            recording=rec,
        )
        rec.log(
            TOO_CLOSE_PATH,
            # above the hulls and the formation's lines (Rerun draws 2D lines at order 30)
            rr.LineStrips2D.from_fields(
                colors=[TOO_CLOSE_RGB],
                radii=0.08,
                labels=["too close"],
                show_labels=True,
                draw_order=40.0,
            ),
            static=True,
        )
        self._static_safety(rec)
        for v in sc.formation.followers:
            rec.log(f"vessels/{v}/z", rr.SeriesLines(names=["z1", "z2", "z3"]), static=True)
            rec.log(f"vessels/{v}/tau", rr.SeriesLines(names=["tau1", "tau2"]), static=True)
            rec.log(f"vessels/{v}/s", rr.SeriesLines(names=["s"]), static=True)
            rec.log(f"vessels/{v}/law", rr.SeriesPoints(names=[LAW_LABEL]), static=True)
            rec.log(f"vessels/{v}/crab", rr.SeriesLines(names=["crab (rad)"]), static=True)
            rec.log(
                f"sea/estimate/{v}",
                rr.SeriesLines(colors=[rgb(v)] * 2, names=[f"{v}: x", f"{v}: y"]),
                static=True,
            )
        self._static_sea(rec)

    def _static_safety(self, rec: rr.RecordingStream) -> None:
        """The obstacles; where the filter is on, the styles of its entities."""
        if len(self.obstacles):
            rec.log("map/obstacles", rr.Points2D(
                self.obstacles[:, :2], radii=self.obstacles[:, 2], colors=[OBSTACLE_RGBA],
                labels=[f"obstacle {k}" for k in range(len(self.obstacles))], show_labels=True,
                draw_order=10.0,
            ), static=True)
        if not self.filter_on:
            return
        followers = self.scenario.formation.followers
        r = self.sensing_range
        rec.log("map/sensing", rr.Ellipses2D.from_fields(
            half_sizes=[(r, r)] * len(followers), line_radii=0.01, draw_order=20.0,
            colors=[(*rgb(v), SENSING_ALPHA) for v in followers],
        ), static=True)
        rec.log("map/contacts", rr.LineStrips2D.from_fields(
            colors=[CONTACT_RGBA], radii=0.008, draw_order=25.0
        ), static=True)
        for kind, colour, radius, label in (("constrained", CONSTRAINED_RGB, 0.035, "filter"),
                                            ("fallback", FALLBACK_RGB, 0.045, "fallback")):
            rec.log(SEGMENT_PATHS[kind], rr.LineStrips2D.from_fields(
                colors=[colour], radii=radius, labels=[label], show_labels=True,
                draw_order=35.0 if kind == "constrained" else 36.0,
            ), static=True)
        for v in followers:
            rec.log(f"vessels/{v}/safety", rr.SeriesLines(
                names=["tau1 change (filter)", "tau2 change (filter)"]
            ), static=True)

    def _static_sea(self, rec: rr.RecordingStream) -> None:
        sea = self.scenario.sea
        current = sea.current
        rec.log("sea/current", rr.SeriesLines(colors=[(0, 0, 0)] * 2, widths=[3.0] * 2,
                                              names=["true x", "true y"]), static=True)
        rec.log("map/current", rr.Arrows2D.from_fields(
            radii=0.04, colors=[(30, 110, 220)], show_labels=True,
            labels=[f"current {current.speed_m_s:g} m/s towards {current.towards_deg:g} deg"],
        ), static=True)
        if sea.wind is not None:
            w = sea.wind
            rec.log("map/wind", rr.Arrows2D.from_fields(
                radii=0.03, colors=[(120, 120, 120)], show_labels=True,
                labels=[f"wind {w.speed_m_s:g} m/s towards {w.towards_deg:g} deg"],
            ), static=True)

    # --- rows ---------------------------------------------------------------------------------

    def log(self, block: RunRecord) -> None:
        """Log a record's messages; streams send their rows once they span their chunk."""
        tr = block.track
        # vessel-major: each vessel's rows together, in step order
        c, r = np.nonzero(tr.present.T)
        if len(c) == 0:
            return
        steps = tr.steps[r]
        pose = tr.pose[r, c]
        self.logged += np.bincount(c, minlength=len(self.vessels))
        self._emit("hull", c, steps, hulls(pose, self.hull_size[c]))
        self._trails(c, steps, pose)
        f = self.follower_index[c]
        has = (block.law[r, c] != NO_LAW) & (f >= 0)
        fi, sd = f[has], steps[has]
        diag = block.diagnostics[r[has], c[has]]
        self._emit("z", fi, sd, diag[:, 2:5])
        self._emit("tau", fi, sd, diag[:, 0:2])
        self._emit("s", fi, sd, diag[:, 5])
        self._emit("law", fi, sd, block.law[r[has], c[has]].astype(float))
        self._emit("estimate", fi, sd, diag[:, 6:8])
        self._emit("crab", fi, sd, diag[:, 8])
        if self.filter_on:
            self._emit("safety", fi, sd, diag[:, _SAFETY : _SAFETY + 2])
        if block.runtime is not None:
            self._runtime(block, c, r, steps)
        self._pairs(block)
        for stream in self.streams:
            stream.newest = max(stream.newest, int(steps.max()))
            self._send(stream, stream.due())

    def close(self) -> None:
        """Send everything buffered."""
        for stream in self.streams:
            self._send(stream, list(stream.rows))

    def _emit(self, kind: str, entity: np.ndarray, step: np.ndarray, values: np.ndarray) -> None:
        if len(entity) == 0:
            return
        entity = entity.astype(np.int32)
        for stream in self.streams:
            rows = stream.rows.setdefault(kind, _Rows())
            assert isinstance(rows, _Rows)
            rows.entity.append(entity)
            rows.step.append(step)
            rows.values.append(values)
            rows.first = min(rows.first, int(step.min()))
            stream.buffered += len(entity)

    def _emit_segments(self, kind: str, steps: np.ndarray, count: np.ndarray,
                       segments: np.ndarray) -> None:
        """Rows of a SEGMENT_PATHS entity: at each of `steps` its `count` of `segments`."""
        if len(steps) == 0:
            return
        for stream in self.streams:
            rows = stream.rows.setdefault(kind, _Segments())
            assert isinstance(rows, _Segments)
            rows.step.append(steps)
            rows.count.append(count)
            rows.segments.append(segments.astype(np.float32))
            rows.first = min(rows.first, int(steps.min()))
            stream.buffered += len(steps)

    def _trails(self, c: np.ndarray, steps: np.ndarray, pose: np.ndarray) -> None:
        # a trail point every TRAIL_EVERY steps, and a vessel's first message; each new point
        # is a row: the segment from the vessel's previous point to it
        first = np.ones(len(c), dtype=bool)
        first[1:] = c[1:] != c[:-1]
        point = (steps % TRAIL_EVERY == 0) | (first & (self._trail_step[c] < 0))
        point &= steps > self._trail_step[c]  # a late message never draws backwards
        i = np.nonzero(point)[0]
        if len(i) == 0:
            return
        cv, xy = c[i], pose[i, :2]
        lead = np.ones(len(i), dtype=bool)
        lead[1:] = cv[1:] != cv[:-1]
        prev = np.empty_like(xy)
        prev[1:] = xy[:-1]
        prev[lead] = self._trail_xy[cv[lead]]
        ok = ~np.isnan(prev[:, 0])
        segments = np.stack([prev, xy], axis=1)[ok].astype(np.float32)
        self._emit("trail", cv[ok], steps[i][ok], segments)
        tail = np.ones(len(i), dtype=bool)
        tail[:-1] = cv[1:] != cv[:-1]
        self._trail_xy[cv[tail]] = xy[tail]
        self._trail_step[cv[tail]] = steps[i][tail]

    def _runtime(self, block: RunRecord, c: np.ndarray, r: np.ndarray, steps: np.ndarray) -> None:
        """The realtime figures of the messages at (r, c), vessel-major: deadline misses and
        send rates where they change and every MISSES_EVERY steps, each send rate row as
        kbit/s on the air on each of its vessel's out-links too; every link age."""
        rt = block.runtime
        assert rt is not None
        misses = rt.deadline_misses[r, c]
        known = misses >= 0
        cm, sm, mm = c[known], steps[known], misses[known]
        row = _every_or_changed(cm, sm, mm, self._misses)
        self._emit("misses", cm[row], sm[row], mm[row].astype(float))
        hz = rt.send_hz[r, c]
        known = ~np.isnan(hz)
        ch, sh, hh = c[known], steps[known], hz[known]
        row = _every_or_changed(ch, sh, hh, self._send_hz)
        ch, sh, hh = ch[row], sh[row], hh[row]
        self._emit("send_hz", ch, sh, hh)
        # each row again for each edge its vessel is the neighbour of
        count = self.out_count[ch]
        at = np.repeat(np.arange(len(ch)), count)
        within = np.arange(len(at)) - np.repeat(np.cumsum(count) - count, count)
        edge = self.out_edges[self.out_first[ch][at] + within]
        self._emit("kbit_s", edge, sh[at], hh[at] * KBIT_S_PER_HZ)
        ages = rt.link_age_s
        k, ra = np.nonzero(~np.isnan(ages.T))
        self._emit("age", k, block.steps[ra], ages[ra, k] * 1000.0)

    def _pairs(self, block: RunRecord) -> None:
        """Edge errors for every edge whose two ends of a step are now known; the formation
        shapes for every SHAPE_EVERY-th step now complete."""
        p = self._pending.merged(block)
        fi, ni = self.edge_ends
        new = p.present[:, fi] & p.present[:, ni] & ~p.done
        e, r = np.nonzero(new.T)
        if len(e):
            if self.schedule is None:
                offsets = self.edge_offsets[e]
            else:  # the slots move: each row against the offsets of its own time
                at = self.schedule.slots_at(self.vessels, p.steps[r] * self.scenario.dt)
                rows = np.arange(len(r))
                offsets = np.zeros((len(r), 3))
                offsets[:, :2] = at[rows, fi[e]] - at[rows, ni[e]]
            position, heading = edge_errors(p.pose[r, fi[e]] - p.pose[r, ni[e]] - offsets)
            self._emit("position", e, p.steps[r], position)
            self._emit("heading", e, p.steps[r], heading)
        p.done |= new
        complete = p.present.all(axis=1)
        shaped = np.nonzero(complete & (p.steps % SHAPE_EVERY == 0))[0]
        if len(shaped):
            self._shapes(p.steps[shaped], p.pose[shaped])
            if self.filter_on:
                self._contacts(p.steps[shaped], p.pose[shaped])
        checked = np.nonzero(complete & (p.steps > self._proximity_step))[0]
        if len(checked):
            if self.filter_on:
                self._filter(p.steps[checked], p.pose[checked], p.safety[checked])
            self._proximity(p.steps[checked], p.pose[checked])
        keep = ~complete & (p.steps > p.steps.max() - KEEP_STEPS)
        self._pending = p.subset(keep)

    def _shapes(self, steps: np.ndarray, pose: np.ndarray) -> None:
        one = np.zeros(len(steps), dtype=np.int64)
        xy = pose[:, :, :2]
        leader = xy[:, self.vessels.index(LEADER)]
        slots = (
            self.slots
            if self.schedule is None
            else self.schedule.slots_at(self.scenario.formation.followers, steps * self.scenario.dt)
        )
        self._emit("slots", one, steps, (leader[:, None, :] + slots).astype(np.float32))
        self._emit("formation", one, steps, xy[:, self.ring].astype(np.float32))
        fi, ni = self.edge_ends
        arrows = np.stack([xy[:, ni], xy[:, fi] - xy[:, ni]], axis=2).astype(np.float32)
        self._emit("graph", one, steps, arrows)
        self._sea(steps, leader)

    def _sea(self, steps: np.ndarray, leader: np.ndarray) -> None:
        """The current (true, and as an arrow) and the mean wind, from the leader's position."""
        sea = self.scenario.sea
        t = steps * self.scenario.dt
        one = np.zeros(len(steps), dtype=np.int64)
        current = np.array([sea.current.velocity(float(x)) for x in t]).reshape(-1, 2)
        self._emit("current", one, steps, current)
        if sea.current.speed_m_s > 0.0:
            arrow = np.stack([leader, current * CURRENT_ARROW_S], axis=1)[:, None]
            self._emit("sea", one, steps, arrow.astype(np.float32))
        if sea.wind is not None:
            w = sea.wind.for_vessel(LEADER)
            wind = np.array([w.velocity(float(x)) for x in t]).reshape(-1, 2)
            arrow = np.stack([leader, wind * WIND_ARROW_S], axis=1)[:, None]
            self._emit("sea", one + 1, steps, arrow.astype(np.float32))

    def _contacts(self, steps: np.ndarray, pose: np.ndarray) -> None:
        """What each vessel senses at complete steps: a segment joining each two vessels
        within the sensing range, and from each follower to the edge of each obstacle within
        it (as common.safety.sensing.in_range has it). A row every such step, empty where
        there are none, so that none stays drawn."""
        xy = pose[:, :, :2]
        r, a, b = pairs_within(xy, np.ones(xy.shape[:2], dtype=bool), self.sensing_range)
        rows, segments = [r], [np.stack([xy[r, a], xy[r, b]], axis=1)]
        if len(self.obstacles):
            own = xy[:, self.followers]  # (n, F, 2)
            centre, radius = self.obstacles[:, :2], self.obstacles[:, 2]
            gap = np.hypot(*np.moveaxis(own[:, :, None] - centre, -1, 0)) - radius
            ro, f, k = np.nonzero(gap <= self.sensing_range)
            rows.append(ro)
            segments.append(np.stack([own[ro, f], self._edge(own[ro, f], k)], axis=1))
        row = np.concatenate(rows)
        order = np.argsort(row, kind="stable")
        self._emit_segments("contacts", steps, np.bincount(row, minlength=len(steps)),
                            np.concatenate(segments)[order])

    def _edge(self, p: np.ndarray, k: np.ndarray) -> np.ndarray:
        """The points of obstacles k's edges nearest the points p."""
        centre, radius = self.obstacles[k, :2], self.obstacles[k, 2:3]
        away = p - centre
        norm = np.hypot(away[:, 0], away[:, 1])[:, None]
        return centre + radius * np.divide(away, norm, out=np.zeros_like(away), where=norm > 0)

    def _filter(self, steps: np.ndarray, pose: np.ndarray, safety: np.ndarray) -> None:
        """At complete steps (each checked once, ascending): each follower's sensing range
        about it, and while its filter is active a segment from it to the contact its
        binding constraint is for (a vessel's position, an obstacle's edge); fallback apart."""
        xy = pose[:, :, :2]
        own = xy[:, self.followers]
        self._emit("sensing", np.zeros(len(steps), dtype=np.int64), steps, own)
        status, ident = safety[:, self.followers, 0], safety[:, self.followers, 1]
        # a contact's ident is a float of the message's: one that names none (NO_CONTACT: the
        # vessel's own way or limits bound) is no line
        r, f = np.nonzero((status > PASS) & (np.abs(ident) < IDENTS) & (ident != NO_CONTACT))
        contact = np.rint(ident[r, f]).astype(np.int64)
        target = np.full((len(r), 2), np.nan)
        vessel = (contact >= 0) & (contact < len(self.column_of))
        col = np.where(vessel, self.column_of[np.where(vessel, contact, 0)], -1)
        target[col >= 0] = xy[r[col >= 0], col[col >= 0]]
        k = OBSTACLE - contact
        charted = (contact < 0) & (k < len(self.obstacles))
        target[charted] = self._edge(own[r[charted], f[charted]], k[charted])
        known = ~np.isnan(target[:, 0])
        fallback = status[r, f] >= FALLBACK
        segments = np.stack([own[r, f], target], axis=1)
        for kind, which in (("constrained", known & ~fallback), ("fallback", known & fallback)):
            count = np.bincount(r[which], minlength=len(steps))
            drawn = count > 0
            # a row while drawn, and an empty one at the first step after: the lines cleared
            shown = drawn | np.r_[self._shown[kind], drawn[:-1]]
            self._emit_segments(kind, steps[shown], count[shown], segments[which])
            self._shown[kind] = bool(drawn[-1])

    def _proximity(self, steps: np.ndarray, pose: np.ndarray) -> None:
        """The closest pair of each complete step (ascending, each checked once): its distance,
        and while it is too close a red segment joining it, cleared at the first step it is
        not. (A vessel's messages arrive in step order, so complete steps come in order.)"""
        xy = pose[:, self.hull_columns, :2]  # the virtual leader is no hull
        d, a, b = fleet_minimum(xy, np.ones(xy.shape[:2], dtype=bool))
        one = np.zeros(len(steps), dtype=np.int64)
        known = np.isfinite(d)
        self._emit("proximity", one[known], steps[known], d[known])
        bad = d < self.safety_distance
        if bad.any():
            r = np.nonzero(bad)[0]
            segments = np.stack([xy[r, a[r]], xy[r, b[r]]], axis=1).astype(np.float32)
            self._emit("too_close", one[r], steps[r], segments)
        before = np.r_[self._too_close, bad[:-1]]
        cleared = steps[before & ~bad]
        if len(cleared):
            # rare (the end of each stretch too close): sent at once, not buffered
            for stream in self.streams:
                rr.send_columns(
                    TOO_CLOSE_PATH,
                    indexes=time_columns(cleared, self.scenario.dt),
                    columns=rr.Clear.columns(is_recursive=[False] * len(cleared)),
                    recording=stream.rec,
                )
        self._proximity_step = int(steps[-1])
        self._too_close = bool(bad[-1])

    # --- sending ------------------------------------------------------------------------------

    def _send(self, stream: Stream, kinds: list[str]) -> None:
        for name in kinds:
            rows = stream.rows.pop(name)  # freed as soon as sent
            if isinstance(rows, _Segments):
                stream.buffered -= rows.size
                _send_segments(stream.rec, SEGMENT_PATHS[name], rows, self.scenario.dt)
                continue
            stream.buffered -= sum(len(e) for e in rows.entity)
            _send_kind(stream.rec, self.kinds[name], rows, self.scenario.dt)


def _every_or_changed(
    c: np.ndarray, steps: np.ndarray, values: np.ndarray, last: np.ndarray
) -> np.ndarray:
    """Which rows of a per-vessel figure are logged: those every MISSES_EVERY steps and those
    where it changed from the vessel's row before. The rows are vessel columns `c` (each
    vessel's together, in the order they came), their steps and values; `last` holds each
    column's value before these rows (what no row has given compares unequal: -1, NaN) and
    is updated to its last one."""
    lead = np.ones(len(c), dtype=bool)
    lead[1:] = c[1:] != c[:-1]
    prev = np.empty_like(values)
    prev[1:] = values[:-1]
    prev[lead] = last[c[lead]]
    tail = np.ones(len(c), dtype=bool)
    tail[:-1] = c[1:] != c[:-1]
    last[c[tail]] = values[tail]
    out: np.ndarray = (steps % MISSES_EVERY == 0) | (values != prev)
    return out


@dataclass
class _Pending:
    """Steps not yet complete, kept for pairing the ends of their edges: which vessels are
    known, their poses, and which edges have been logged."""

    steps: np.ndarray
    present: np.ndarray
    pose: np.ndarray
    done: np.ndarray
    safety: np.ndarray  # (S, V, 2) the filter's status and contact (NaN: none)

    @classmethod
    def empty(cls, nv: int, ne: int) -> _Pending:
        return cls(
            np.zeros(0, dtype=np.int64),
            np.zeros((0, nv), dtype=bool),
            np.zeros((0, nv, 3)),
            np.zeros((0, ne), dtype=bool),
            np.zeros((0, nv, 2)),
        )

    def merged(self, block: RunRecord) -> _Pending:
        tr = block.track
        ne = self.done.shape[1]
        safety = block.diagnostics[:, :, [STATUS, CONTACT]]
        if len(self.steps) == 0:
            return _Pending(tr.steps, tr.present, tr.pose, np.zeros((len(tr.steps), ne), bool),
                            safety)
        steps = np.union1d(self.steps, tr.steps)
        mine, theirs = np.searchsorted(steps, self.steps), np.searchsorted(steps, tr.steps)
        nv = self.present.shape[1]
        out = _Pending(
            steps,
            np.zeros((len(steps), nv), dtype=bool),
            np.full((len(steps), nv, 3), np.nan),
            np.zeros((len(steps), ne), dtype=bool),
            np.full((len(steps), nv, 2), np.nan),
        )
        for rows, present, pose, filtered in ((mine, self.present, self.pose, self.safety),
                                              (theirs, tr.present, tr.pose, safety)):
            r, c = np.nonzero(present)
            out.present[rows[r], c] = True
            out.pose[rows[r], c] = pose[r, c]
            out.safety[rows[r], c] = filtered[r, c]
        out.done[mine] = self.done
        return out

    def subset(self, keep: np.ndarray) -> _Pending:
        return _Pending(self.steps[keep], self.present[keep], self.pose[keep], self.done[keep],
                        self.safety[keep])


_INDEX = [
    pa.field("step", pa.int64(), metadata={"rerun:kind": "index", "rerun:index_name": "step"}),
    pa.field(
        "sim_time",
        pa.duration("ns"),
        metadata={"rerun:kind": "index", "rerun:index_name": "sim_time"},
    ),
]


def time_columns(steps: np.ndarray, dt: float) -> list[rr.TimeColumn]:
    """The two timelines of rows at `steps`, for rr.send_columns."""
    nanos = np.round(steps * dt * 1e9).astype(np.int64)
    return [
        rr.TimeColumn("step", sequence=steps),
        rr.TimeColumn("sim_time", duration=nanos.astype("timedelta64[ns]")),
    ]


def _send_kind(rec: rr.RecordingStream, kind: _Kind, rows: _Rows, dt: float) -> None:
    """Send one kind's buffered rows: each entity's rows in the order given, entities whose
    rows have the same steps in one record batch."""
    entity = np.concatenate(rows.entity)
    order = np.argsort(entity, kind="stable")
    entity = entity[order]
    step = np.concatenate(rows.step)[order]
    values = np.concatenate(rows.values)  # gathered once per group, through `order`
    starts = np.flatnonzero(np.r_[True, entity[1:] != entity[:-1]])
    ends = np.r_[starts[1:], len(entity)]
    groups: dict[bytes, list[int]] = {}
    for i, (a, b) in enumerate(zip(starts.tolist(), ends.tolist(), strict=True)):
        groups.setdefault(step[a:b].tobytes(), []).append(i)
    chunks: list[Chunk] = []
    for members in groups.values():
        index = step[starts[members[0]] : ends[members[0]]]
        n = len(index)
        take = np.concatenate([np.arange(starts[m], ends[m]) for m in members])
        nanos = np.round(index * dt * 1e9).astype(np.int64)
        arrays: list[pa.Array] = [pa.array(index), pa.array(nanos, pa.duration("ns"))]
        fields = list(_INDEX)
        group = values[order[take]]
        ids = entity[starts[members]].tolist()
        for comp, comp_fields in zip(kind.components, kind.fields, strict=True):
            arr = _nested(comp.type, comp.shape(group))
            arrays += [arr.slice(j * n, n) for j in range(len(members))]
            fields += [comp_fields[e] for e in ids]
        batch = pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields))
        chunks += Chunk.from_record_batch(batch)
    rr.send_chunks(chunks, recording=rec)


def _send_segments(rec: rr.RecordingStream, path: str, rows: _Segments, dt: float) -> None:
    """Send one SEGMENT_PATHS entity's buffered rows (their steps ascending, as given)."""
    steps = np.concatenate(rows.step)
    rr.send_columns(
        path,
        indexes=time_columns(steps, dt),
        columns=rr.LineStrips2D.columns(strips=np.concatenate(rows.segments)).partition(
            np.concatenate(rows.count).tolist()
        ),
        recording=rec,
    )


def reference_path(scenario: Scenario) -> list[tuple[float, float]]:
    """The leader's reference path, every step of the run."""
    leader = LeaderStepper(scenario)
    theta, path = scenario.leader.theta0, []
    for k in range(scenario.steps + 1):
        path.append(leader.message(k, theta).pose[:2])
        if k < scenario.steps:
            theta = leader.next_heading(k, theta)
    return path


def open_recording(
    scenario: Scenario,
    path: Path,
    viewer_url: str | None = None,
    file_chunk_s: float = FILE_CHUNK_S,
    live_chunk_s: float = LIVE_CHUNK_S,
    live_series_chunk_s: float = LIVE_SERIES_CHUNK_S,
    footer: bool = True,
) -> FleetLogger:
    """A logger writing `path` and, given a viewer's gRPC address, streaming to it live, its
    static entities logged. Close it with close_recording(), which renames the file, written
    as PATH.partial, to PATH: a killed process leaves no recording.rrd that looks whole.

    `footer`: end the file with Rerun's footer, an index of every chunk, for random access
    (rerun.chunk.RrdReader.store). Rerun holds that index in memory until the file is closed,
    1-2 KB a chunk: a process that records for as long as the fleet runs (the observer)
    writes without it, and its memory stays flat (docs/viewing.md)."""
    # one recording, whichever way it is seen: the file and the live view share its id
    recording_id = str(uuid.uuid4())
    bp = blueprint(scenario)
    file = rr.RecordingStream(APP_ID, recording_id=recording_id)
    file.save(atomic_file.partial_path(path), default_blueprint=bp, write_footer=footer)
    steps = _steps(scenario, file_chunk_s)
    streams = [Stream(file, steps, steps)]
    abandoned: list[rr.RecordingStream] = []
    if viewer_url is not None:
        live = rr.RecordingStream(APP_ID, recording_id=recording_id)
        if _connect_live(live, viewer_url, bp):
            streams.append(
                Stream(live, _steps(scenario, live_chunk_s), _steps(scenario, live_series_chunk_s))
            )
        else:
            print(
                f"observer: the viewer at {viewer_url} took no data in "
                f"{LIVE_CONNECT_TIMEOUT_S:.0f} s; recording to the file only",
                file=sys.stderr,
                flush=True,
            )
            abandoned.append(live)
    logger = FleetLogger(scenario, streams)
    logger.abandoned = abandoned
    logger.path = path
    logger.static()
    return logger


def _connect_live(live: rr.RecordingStream, url: str, bp: rrb.Blueprint) -> bool:
    """Point ``live`` at the viewer at ``url``, waiting at most LIVE_CONNECT_TIMEOUT_S: on a
    thread, since the call may block on a viewer that never reads (it releases the GIL)."""
    connected = threading.Event()

    def connect() -> None:
        live.set_sinks(rr.GrpcSink(url), default_blueprint=bp)
        connected.set()

    threading.Thread(target=connect, name="rerun-connect", daemon=True).start()
    return connected.wait(LIVE_CONNECT_TIMEOUT_S)


def _steps(scenario: Scenario, seconds: float) -> int:
    return max(1, round(seconds / scenario.dt))


def close_recording(logger: FleetLogger, live_timeout_s: float = LIVE_FLUSH_TIMEOUT_S) -> bool:
    """Send what is buffered and close the file; then give a live viewer up to
    `live_timeout_s` to take the rest. False if it did not (or never took the connection):
    Rerun would then block the process's exit until the viewer reads, so such a process
    should leave with os._exit."""
    logger.close()
    file, *live = logger.streams
    file.rec.flush()
    file.rec.disconnect()
    if logger.path is not None:
        atomic_file.commit(logger.path)
    taken = not logger.abandoned
    for stream in live:
        try:
            stream.rec.flush(timeout_sec=live_timeout_s)
        except RuntimeError:  # a viewer that does not read: leave it
            taken = False
        else:
            stream.rec.disconnect()
    return taken
