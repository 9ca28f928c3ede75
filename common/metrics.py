"""Formation metrics: per edge |(q~_ij)_xy| (eq. 4) and the heading error over time, the settle
time, the final error and the maximum error."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from common.graph import Formation
from common.messages import StateMessage
from common.model import Vec3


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


def edge_series(formation: Formation, rows: Iterable[StateMessage]) -> list[EdgeSeries]:
    poses: dict[int, dict[int, Vec3]] = {v: {} for v in formation.vessels}
    times: dict[int, float] = {}
    for r in rows:
        poses[r.vessel][r.step] = r.pose
        times[r.step] = r.t
    out = []
    for e in formation.edges:
        pi, pj = poses[e.follower], poses[e.neighbour]
        steps = sorted(set(pi) & set(pj))
        a = np.array([pi[k] for k in steps], dtype=float).reshape(-1, 3)
        b = np.array([pj[k] for k in steps], dtype=float).reshape(-1, 3)
        d = a - b - np.array(e.offset)
        out.append(
            EdgeSeries(
                e.name,
                np.array([times[k] for k in steps], dtype=float),
                np.nan_to_num(np.hypot(d[:, 0], d[:, 1]), nan=np.inf),
                d[:, 2],
            )
        )
    return out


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
    formation: Formation, rows: Iterable[StateMessage], tolerance: float, final_window: float
) -> FleetMetrics:
    edges = {s.name: edge_metrics(s, tolerance, final_window) for s in edge_series(formation, rows)}
    settles = [m.settle_time_s for m in edges.values()]
    converged = all(s is not None for s in settles)
    return FleetMetrics(
        max(s for s in settles if s is not None) if converged and settles else None,
        max(m.final_error_m for m in edges.values()),
        max(m.max_error_m for m in edges.values()),
        converged,
        edges,
    )
