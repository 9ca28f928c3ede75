"""A real leader's tracking of its reference: |(q_0 - q_r)_xy| and the heading error over time,
the settle time, the final error and the maximum error, as a follower edge's formation errors
are measured (common.results.metrics).

A real leader ([leader] kind = "vessel", common.control.tracking) runs the follower law with
the reference r as its sole in-neighbour, w_0r = 1 and l_0r = 0 (REFERENCE_EDGE). Eq. 4 then
reads

    q~_0 = sum_j w_0j (q_0 - q_j - l_0j) = q_0 - q_r                                   (4)

so the leader's tracking error is the error of the pseudo-edge 0 <- r, and it is measured with
metrics.py's own definitions: edge_errors for |(q~_0)_xy| and the wrapped heading error,
edge_metrics for the settle time (the first time after which |(q~_0)_xy| stays below the
scenario's tolerance_m to the end), the final error (its maximum over the last final_window_s)
and the maximum error. In a current the heading error does not go to zero: the leader steers to
theta_r plus its crab (docs/method.md, 7.5), so only the position error is settled on.

q_r(t) is the reference the leader tracked: the scenario's leader path, which for a run under
an operator's commands is the commanded one (common.mission.replay.commanded: the scenario a
run's results are made with), its position from the path at t = k dt and its heading theta_r
walked on from theta0 by eq. 2 (reference.advance_heading), step by step from step 0, as the
leader walks it (common.simulation.vessels.LeaderStepper, common.control.tracking); its pose is
reference.leader_sample's q. A virtual leader is the reference itself: it has no tracking
error, and leader_tracking gives None.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from flotilla.common.control.reference import advance_heading, leader_sample
from flotilla.common.control.tracking import REFERENCE_EDGE
from flotilla.common.formation.graph import LEADER
from flotilla.common.results.metrics import (
    EdgeMetrics,
    EdgeSeries,
    as_track,
    edge_errors,
    edge_metrics,
)
from flotilla.common.results.record import RunRecord, Track
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire.messages import StateMessage

TRACKING_EDGE = f"{LEADER}<-r"  # the pseudo-edge's name: vessel 0 listening to its reference


@dataclass(frozen=True, slots=True)
class LeaderTracking:
    """The leader's errors against its reference at the steps it was recorded (series: t,
    |(q_0 - q_r)_xy|, (q_0 - q_r)_theta wrapped), and their metrics."""

    series: EdgeSeries
    metrics: EdgeMetrics


def reference_poses(scenario: Scenario, steps: np.ndarray) -> np.ndarray:
    """q_r = (x_r, y_r, theta_r) at each of `steps` (ascending, distinct): the pose of
    reference.leader_sample at t = k dt, theta_r walked by eq. 2 from theta0 over every step
    from 0 (the heading at step k depends on all before it)."""
    sc = scenario
    model, path, dt = sc.reference_model, sc.leader.path, sc.dt
    out = np.empty((len(steps), 3))
    theta, walked = sc.leader.theta0, 0
    for n, step in enumerate(steps.tolist()):
        for k in range(walked, step):
            theta = advance_heading(model, path, theta, k * dt, dt)
        walked = step
        out[n] = leader_sample(model, path, theta, step * dt).q
    return out


def leader_tracking(
    scenario: Scenario, rows: Track | RunRecord | Iterable[StateMessage]
) -> LeaderTracking | None:
    """Vessel 0's tracking of its reference over the run of `rows`, with the scenario's
    tolerance_m and final_window_s (the module docstring); None for a virtual leader.
    `scenario` is the one the run was made with, its commands applied (replay.commanded)."""
    if scenario.leader.vessel is None:
        return None
    track = as_track(scenario.formation, rows)
    i = track.column[LEADER]
    kept = track.present[:, i]
    q0 = track.pose[kept, i]
    d = q0 - reference_poses(scenario, track.steps[kept]) - np.asarray(REFERENCE_EDGE.offset)
    position, heading = edge_errors(d)
    series = EdgeSeries(TRACKING_EDGE, track.t[kept, i], position, heading)
    m = scenario.metrics
    return LeaderTracking(series, edge_metrics(series, m.tolerance_m, m.final_window_s))
