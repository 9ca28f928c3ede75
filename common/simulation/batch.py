"""Many independent runs, one after another in one process: the batch engine's core.

Each run is `simulate`'s, compiled where the compiled engine models it (common.simulation.plan)
and interpreted elsewhere, so that every run of a batch is its own `simulate` run; what a batch
adds is that runs made from one scenario (a Monte Carlo's draws, a sweep's cells) share the
parts of their plans that are the same (the leader's messages, the slots), and that a run's
result is its track alone, never its messages.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from flotilla.common.results.record import Track, merge_tracks
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.compiled import MESSAGE_COLUMNS
from flotilla.common.simulation.fleet import Engine, simulate_records
from flotilla.common.simulation.plan import (
    FleetPlan,
    fleet_plan,
    run_plan,
    starts_alone_differ,
    track_of_rows,
    unsupported,
)


def batch_tracks(scenarios: Iterable[Scenario], engine: Engine = "compiled") -> Iterator[Track]:
    """Each scenario's track (every vessel's pose at every step), in order: the same as
    simulate_records' of each alone."""
    return Batch(engine).tracks(scenarios)


class Batch:
    """Runs one after another, each lending its plan to the next (fleet_plan's `like`): a
    worker that keeps one takes a study's chunks, the first run's plan paid once."""

    def __init__(self, engine: Engine = "compiled") -> None:
        self.engine = engine
        self.like: tuple[Scenario, FleetPlan] | None = None
        self.last_engine: Engine = engine  # what the last run ran on: interpreted where the
        # compiled engine does not model it, or where it left the plausibility bounds

    def tracks(self, scenarios: Iterable[Scenario]) -> Iterator[Track]:
        for sc in scenarios:
            yield self.track(sc)

    def track(self, sc: Scenario) -> Track:
        like = self.like
        shares = like is not None and starts_alone_differ(sc, like[0])
        self.last_engine = "scalar"
        if self.engine == "scalar" or (not shares and unsupported(sc) is not None):
            return merge_tracks([r.track for r in simulate_records(sc, "scalar")])
        plan = fleet_plan(sc, like)
        self.like = (sc, plan)
        rows = np.zeros((sc.steps + 1, len(plan.vessels), MESSAGE_COLUMNS))
        if run_plan(plan, 0, sc.steps + 1, rows) >= 0:
            # it left the plausibility bounds: the reference's run, as simulate would give
            return merge_tracks([r.track for r in simulate_records(sc)])
        self.last_engine = "compiled"
        return track_of_rows(plan, 0, rows)
