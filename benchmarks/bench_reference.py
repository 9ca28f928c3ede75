"""Benchmark: real-time factor of the reference simulation (`flotilla simulate`), compiled and
interpreted, and the cost of one vessel's step as a vessel process runs it (interpreted).

Prints figures; asserts nothing. Run with `make bench` or `.venv/bin/python benchmarks/...`.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

from flotilla.common.control.reference import Path, WaypointPath
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate, simulate_records
from flotilla.common.simulation.vessels import LeaderStepper, make_follower
from flotilla.common.wire.messages import StateMessage
from flotilla.launch.inputs.scenario_file import load_scenario


def best_of(repeats: int, run: Callable[[], float]) -> float:
    """The fastest of `repeats` runs: the figure least disturbed by whatever else runs."""
    return min(run() for _ in range(repeats))


def follower_step_us(sc: Scenario, rows: list[StateMessage], vessel: int) -> float:
    """Mean time of one follower step as a vessel process takes it (receive each in-neighbour's
    message, step, advance), replaying the in-neighbours' messages of a reference run over
    nominal links."""
    inbox: list[list[StateMessage]] = [[] for _ in range(sc.steps + 1)]
    ins = set(sc.formation.in_neighbours(vessel))
    for r in rows:
        if r.vessel in ins:
            inbox[r.step].append(r)

    def run() -> float:
        f = make_follower(sc, vessel)
        dt, last = sc.dt, sc.steps
        start = time.perf_counter()
        for k, msgs in enumerate(inbox):
            now = k * dt
            for m in msgs:
                f.receive(m, now)
            msg = f.step(k, now)
            if k < last:
                f.advance(msg)
        return (time.perf_counter() - start) / len(inbox) * 1e6

    return best_of(5, run)


def leader_step_us(sc: Scenario) -> float:
    """Mean time of one virtual-leader step (its message, then its next heading)."""

    def run() -> float:
        leader = LeaderStepper(sc)
        theta = sc.leader.theta0
        start = time.perf_counter()
        for k in range(sc.steps):
            leader.message(k, theta)
            theta = leader.next_heading(k, theta)
        return (time.perf_counter() - start) / sc.steps * 1e6

    return best_of(5, run)


def per_call_us(f: Callable[[float], object], ts: list[float]) -> float:
    """Best of 7 of the mean time of f(t) over ts."""
    n = 5

    def run() -> float:
        start = time.perf_counter()
        for _ in range(n):
            for t in ts:
                f(t)
        return (time.perf_counter() - start) / (n * len(ts)) * 1e6

    return best_of(7, run)


def path_evaluation() -> None:
    """What the leader's reference costs to evaluate: at() once a step, velocity_acceleration()
    five times (advance_heading's RK4 substeps); a waypoint path on its legs and its turns,
    against scipy's BPoly called for each derivative, which it replaces."""
    print("\nreference path evaluation (us per call, best of 7):")
    print(f"  {'path':<30} {'at':>6} {'velocity_acceleration':>22}")

    def row(label: str, path: Path, ts: list[float]) -> None:
        at, va = per_call_us(path.at, ts), per_call_us(path.velocity_acceleration, ts)
        print(f"  {label:<30} {at:>6.2f} {va:>22.2f}")

    for name in ("paper", "large_fleet"):
        path = load_scenario(name).leader.path
        row(f"{type(path).__name__} ({name})", path, [k * 0.0137 for k in range(2000)])
    survey = load_scenario("survey").leader.path
    assert isinstance(survey, WaypointPath)
    ts = [survey.end_time * (k + 0.5) / 2000 for k in range(2000)]
    turns = survey.turn_spans()
    on_turn = [t for t in ts if any(a < t < b for a, b in turns)]
    on_leg = [t for t in ts if not any(a < t < b for a, b in turns)]
    row("WaypointPath, legs (survey)", survey, on_leg)
    row("WaypointPath, turns (survey)", survey, on_turn)
    one = per_call_us(survey.bpolys()[1], on_turn)
    print(f"  {'scipy BPoly, turns':<30} {5 * one:>6.2f} {2 * one:>22.2f}"
          f"   (one derivative BPoly: {one:.2f} us a call)")


def main(repeats: int = 5) -> None:
    print("`flotilla simulate`'s stepping, into records (median of 5, after one to warm up):")
    print(f"{'scenario':>14} {'engine':>9} {'vessels':>7} {'steps':>6} {'wall':>9} "
          f"{'x real time':>12}")
    for name in ("paper", "large_fleet", "survey"):
        sc = load_scenario(name)
        for engine in ("compiled", "scalar"):
            walls = []
            for _ in range(repeats + 1):
                start = time.perf_counter()
                for _ in simulate_records(sc, engine):  # type: ignore[arg-type]
                    pass
                walls.append(time.perf_counter() - start)
            wall = statistics.median(walls[1:])
            per = wall / (sc.steps * len(sc.formation.vessels)) * 1e6
            print(
                f"{name:>14} {engine:>9} {len(sc.formation.vessels):>7} {sc.steps:>6} "
                f"{wall:>7.3f} s {sc.duration / wall:>11.1f}x   ({per:.2f} us per vessel-step)"
            )

    sc = load_scenario("paper")
    rows = simulate(sc)
    print("\none step as a vessel process takes it (paper, nominal links; best of 5 runs):")
    for v in (1, 4):
        label = f"follower {v} (listens to {list(sc.formation.in_neighbours(v))})"
        print(f"  {label:<30} {follower_step_us(sc, rows, v):5.1f} us per step")
    print(f"  {'leader':<30} {leader_step_us(sc):5.1f} us per step")
    survey = load_scenario("survey")
    print(f"  {'leader (survey, waypoints)':<30} {leader_step_us(survey):5.1f} us per step")
    path_evaluation()


if __name__ == "__main__":
    main()
