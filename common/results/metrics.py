"""Formation metrics: per edge |(q~_ij)_xy| (eq. 4) and the heading error over time, the settle
time, the final error and the maximum error, computed on a run's columns (common.results.record)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from flotilla.common.formation.changes import FormationSchedule
from flotilla.common.formation.graph import Formation
from flotilla.common.results.record import RunRecord, Track, record_of
from flotilla.common.wire.messages import StateMessage


@dataclass(frozen=True, slots=True)
class EdgeSeries:
    """Errors of one edge i <- j at the steps where both vessels were recorded."""

    name: str
    t: np.ndarray
    position: np.ndarray
    heading: np.ndarray


@dataclass(frozen=True, slots=True)
class EdgeMetrics:
    settle_time_s: float | None
    final_error_m: float
    max_error_m: float


@dataclass(frozen=True, slots=True)
class FleetMetrics:
    settle_time_s: float | None
    final_error_m: float
    max_error_m: float
    converged: bool
    edges: Mapping[str, EdgeMetrics]


def edge_series(
    formation: Formation,
    rows: Track | RunRecord | Iterable[StateMessage],
    schedule: FormationSchedule | None = None,
) -> list[EdgeSeries]:
    """Every edge's errors; against the slots of `schedule` as they move, if it has changes."""
    track = as_track(formation, rows)
    col = track.column
    out = []
    for e in formation.edges:
        i, j = col[e.follower], col[e.neighbour]
        both = track.present[:, i] & track.present[:, j]
        kept: slice | np.ndarray = slice(None) if both.all() else both  # views, not copies
        t = track.t[kept, i]
        offset = (
            np.asarray(e.offset)
            if schedule is None or schedule.static
            else schedule.offsets_at(e.follower, e.neighbour, t)
        )
        position, heading = edge_errors(track.pose[kept, i] - track.pose[kept, j] - offset)
        out.append(EdgeSeries(e.name, t, position, heading))
    return out


def edge_errors(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|(q~_ij)_xy| and (q~_ij)_theta within [-pi, pi) of rows q~_ij = q_i - q_j - l_ij (eq. 4).

    The heading error is wrapped: a vessel a full turn round from its neighbour points the
    same way (headings themselves stay unwrapped). A diverged (NaN) position error is inf.
    """
    position = np.nan_to_num(np.hypot(d[:, 0], d[:, 1]), nan=np.inf)
    return position, np.remainder(d[:, 2] + np.pi, 2.0 * np.pi) - np.pi


def as_track(formation: Formation, rows: Track | RunRecord | Iterable[StateMessage]) -> Track:
    if isinstance(rows, Track):
        return rows
    if isinstance(rows, RunRecord):
        return rows.track
    return record_of(rows, formation.vessels).track


def settle_time(t: np.ndarray, err: np.ndarray, tolerance: float) -> float | None:
    """The first time after which err stays below tolerance to the end; None if it never does."""
    # written as "not below" so that a diverged (NaN) error never counts as settled
    if len(err) == 0 or not err[-1] < tolerance:
        return None
    above = np.nonzero(~(err < tolerance))[0]
    return float(t[0]) if len(above) == 0 else float(t[above[-1] + 1])


def edge_metrics(series: EdgeSeries, tolerance: float, final_window: float) -> EdgeMetrics:
    if len(series.t) == 0:
        return EdgeMetrics(None, math.inf, math.inf)
    final = series.position[series.t >= series.t[-1] - final_window - 1e-9]
    return EdgeMetrics(
        settle_time(series.t, series.position, tolerance),
        float(final.max()),
        float(series.position.max()),
    )


def fleet_metrics(
    formation: Formation,
    rows: Track | RunRecord | Iterable[StateMessage],
    tolerance: float,
    final_window: float,
    schedule: FormationSchedule | None = None,
) -> FleetMetrics:
    edges = {
        s.name: edge_metrics(s, tolerance, final_window)
        for s in edge_series(formation, rows, schedule)
    }
    settles = [m.settle_time_s for m in edges.values()]
    converged = all(s is not None for s in settles)
    return FleetMetrics(
        max(s for s in settles if s is not None) if converged and settles else None,
        max(m.final_error_m for m in edges.values()),
        max(m.max_error_m for m in edges.values()),
        converged,
        edges,
    )
