"""`flotilla simulate`: the reference simulation of the whole fleet in one process."""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from flotilla.agents import atomic_file
from flotilla.common.results.record import merge_tracks
from flotilla.common.scenario.bounds import HEADING_RAD, POSITION_M, SEED, Bound
from flotilla.common.scenario.montecarlo import Draw, DrawPlan, PoseBox, draw_scenarios
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.sea import check_types
from flotilla.common.scenario.table import ScenarioError
from flotilla.common.simulation.batch import Batch
from flotilla.common.simulation.fleet import Engine, simulate_records
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.commands_file import (
    Commands,
    add_commands_argument,
    apply_commands_argument,
    commands_document,
    write_records,
)
from flotilla.launch.inputs.flags import (
    EXIT_SAFETY_VIOLATION,
    add_fail_on_violation_argument,
    bounded,
    count,
    field_flag,
    verdict_exit,
)
from flotilla.launch.inputs.network_flags import add_network_arguments, apply_network_arguments
from flotilla.launch.inputs.scenario_file import keep_with_run, load_scenario, resolve
from flotilla.launch.inputs.sea_flags import (
    add_sea_arguments,
    apply_sea_arguments,
    check_sea,
    in_current,
)
from flotilla.launch.results.files import (
    RunFilesWriter,
    intervention_tracker,
    metrics_document,
    run_approach,
    run_leader_tracking,
    run_metrics,
    violated,
    write_metrics,
)
from flotilla.launch.results.merge import report
from flotilla.launch.results.run_dir import MONTE_CARLO_FILES, RUN_FILES, add_force_argument, claim
from flotilla.launch.results.sea_summary import current_document, plus_minus
from flotilla.launch.results.study_figures import MONTE_CARLO_PNG, write_monte_carlo_figure
from flotilla.launch.studies.batch_pool import MAX_JOBS, batch_runs
from flotilla.launch.studies.closeness import (
    NOT_RUN,
    any_violates,
    closeness_line,
    closeness_summary,
    run_closeness,
)

MAX_DRAWS = 100_000  # --monte-carlo


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help="run the whole fleet in one process (the reference)",
        description="Run the reference simulation: every vessel in one process, stepped in "
        "topological order. Writes DIR/trajectory.csv, DIR/metrics.json and DIR/recording.rrd. "
        "Exit code 0 converged (with --monte-carlo: every draw), 1 not converged, 2 bad input, "
        f"{EXIT_SAFETY_VIOLATION} with --fail-on-violation: two vessels came closer than the "
        "safety distance.",
    )
    p.add_argument("scenario", help="scenario file, or the name of a bundled one (paper, ...)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/NAME)")
    p.add_argument("--plot", action="store_true", help="write DIR/errors.png and DIR/paths.png")
    add_force_argument(p)
    add_network_arguments(p)
    add_sea_arguments(p)
    add_commands_argument(p)
    mc = p.add_argument_group("Monte Carlo")
    mc.add_argument(
        "--monte-carlo",
        type=count(0, MAX_DRAWS),
        metavar="N",
        default=0,
        help="run N draws of random initial poses instead of the scenario's (and of what "
        "--model-error and --current-max draw)",
    )
    mc.add_argument("--seed", type=count(0, SEED), default=0, help="seed of the draws (default 0)")
    mc.add_argument(
        "--box",
        type=bounded(Bound(-POSITION_M, POSITION_M, "m")),
        nargs=4,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX"),
        default=(-5.0, 5.0, -5.0, 5.0),
        help="box of initial positions, m",
    )
    mc.add_argument(
        "--heading-range",
        type=bounded(Bound(-HEADING_RAD, HEADING_RAD, "rad")),
        nargs=2,
        metavar=("LO", "HI"),
        default=(-math.pi, math.pi),
        help="range of initial headings, rad",
    )
    mc.add_argument(
        "--keep-poses",
        action="store_true",
        help="keep the scenario's initial poses instead of drawing them",
    )
    mc.add_argument(
        "--model-error",
        type=field_flag("plant.error"),
        default=None,
        metavar="X",
        help="each draw's plant off its model by up to X (0.3: each coefficient within "
        "+-30 %%), under a seed of its own from --seed (0: none; default: the scenario's [plant])",
    )
    mc.add_argument(
        "--current-max",
        type=field_flag("current.speed"),
        default=None,
        metavar="SPEED",
        help="each draw a current of a speed uniform in [0, SPEED] m/s towards a direction "
        "uniform in [0, 360) degrees (default: the scenario's [current])",
    )
    mc.add_argument(
        "--jobs",
        type=count(1, MAX_JOBS),
        default=os.cpu_count() or 1,
        help="parallel simulations (default: the number of cores)",
    )
    add_fail_on_violation_argument(p, "the run (with --monte-carlo: of any draw)")
    p.add_argument(
        "--engine",
        choices=("compiled", "scalar"),
        default="compiled",
        help="compiled: the kernel compiled, many runs at a time (the default, where it models "
        "the scenario); scalar: interpreted, one vessel step at a time, as a vessel process "
        "runs it. The same numbers either way",
    )
    p.set_defaults(handler=run)


def output_dir(args: argparse.Namespace, scenario: Scenario, names: tuple[str, ...]) -> Path:
    """The run directory, claimed for files `names` (a run's own, or Monte Carlo's)."""
    out: Path = args.out or Path("runs") / scenario.name
    # a simulation replaces a `flotilla run`'s vessel logs too: none may be left beside it
    claim(out, names, args.force, vessels=names == RUN_FILES, source=resolve(args.scenario))
    return out


def run(args: argparse.Namespace) -> int:
    scenario = apply_network_arguments(load_scenario(args.scenario), args)
    scenario = apply_sea_arguments(scenario, args)
    # read (and a script decided) before the run directory is claimed: FILE may be DIR's own
    scenario, commands = apply_commands_argument(scenario, args, "simulate")
    if args.monte_carlo < 0:
        raise UsageError(f"--monte-carlo {args.monte_carlo}: must be a positive count")
    if args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be at least 1")
    if args.monte_carlo:
        plan = draw_plan(args, scenario)
        out = output_dir(args, scenario, MONTE_CARLO_FILES)
        return monte_carlo(scenario, out, plan, args.jobs, args.engine, args.fail_on_violation)
    for flag, dest in DRAW_FLAGS:
        if getattr(args, dest) not in (None, False):
            raise UsageError(f"{flag} says what Monte Carlo draws: give --monte-carlo N too")
    out = output_dir(args, scenario, RUN_FILES)
    keep_with_run(args.scenario, out)
    extra: dict[str, Any] = {}
    if commands is not None:  # the run keeps the records it replayed, as a live run does
        write_records(out, commands)
        extra["commands"] = commands_document(commands, scenario.dt)
    doc = simulate_to(scenario, out, engine=args.engine, extra=extra, commands=commands).doc
    report(doc, out, args.plot)
    return verdict_exit(doc["converged"], violated(doc), args.fail_on_violation)


DRAW_FLAGS = (("--model-error", "model_error"), ("--current-max", "current_max"),
              ("--keep-poses", "keep_poses"))


def draw_plan(args: argparse.Namespace, scenario: Scenario) -> DrawPlan:
    """What each Monte Carlo draw changes, every flag checked: the fastest current drawn
    against the vessel types, as --current is."""
    box = None
    if not args.keep_poses:
        try:
            box = PoseBox(*args.box, *args.heading_range)
        except ValueError as exc:
            raise UsageError(f"--box/--heading-range: {exc}") from None
    if args.current_max is not None:
        if args.current is not None:
            raise UsageError("--current-max draws each run's current: leave out --current")
        fastest = in_current(scenario, args.current_max, 0.0)
        check_sea(fastest, f"--current-max {args.current_max:g}")
    if box is None and args.model_error is None and args.current_max is None:
        raise UsageError("--keep-poses: then nothing is drawn and every run is the same: "
                         "give --model-error or --current-max")
    return DrawPlan(args.monte_carlo, args.seed, box, args.model_error, args.current_max)


@dataclass
class Timings:
    """Seconds spent on each part of a simulation and its results."""

    stepping: float = 0.0  # the simulation itself, into records (results.record)
    csv: float = 0.0
    recording: float = 0.0
    metrics: float = 0.0  # metrics.json, the closest approach included ...
    proximity: float = 0.0  # ... of which the closest approach

    @property
    def results(self) -> float:
        return self.csv + self.recording + self.metrics


@dataclass
class Simulated:
    doc: dict[str, Any]
    timings: Timings


def simulate_to(
    scenario: Scenario, out: Path, recording: bool = True, engine: Engine = "compiled",
    extra: dict[str, Any] | None = None, commands: Commands | None = None,
) -> Simulated:
    """Simulate, writing trajectory.csv, recording.rrd and metrics.json as the steps come: a
    block of steps at a time, so that what is kept is the fleet's track alone. Each is written
    under a temporary name and renamed when whole, metrics.json last: killed, it leaves none.
    `extra`: more of metrics.json (e.g. the commands replayed); `commands`: those the scenario
    was commanded with, for the recording."""
    times = Timings()
    tracks = []
    filtered = intervention_tracker(scenario)
    filtering = 0.0  # the interventions' share of the metrics, taken as the blocks come
    with RunFilesWriter(out, scenario, recording, commands) as files:
        for block in _timed(simulate_records(scenario, engine), times, "stepping"):
            tracks.append(block.track)
            t0 = time.perf_counter()
            filtered.add(block)
            filtering += time.perf_counter() - t0
            files.write(block)
    times.csv, times.recording = files.csv_s, files.recording_s
    t0 = time.perf_counter() - filtering
    track = merge_tracks(tracks)
    metrics = run_metrics(scenario, track)
    t1 = time.perf_counter()
    approach = run_approach(scenario, track)
    times.proximity = time.perf_counter() - t1
    doc = metrics_document(
        scenario, "reference", metrics, times.stepping, {"complete": True, **(extra or {})},
        approach,
        filtered.result(),
        leader=run_leader_tracking(scenario, track),
    )
    write_metrics(out / "metrics.json", doc)
    times.metrics = time.perf_counter() - t0
    return Simulated(doc, times)


_T = TypeVar("_T")


def _timed(items: Iterable[_T], times: Timings, name: str) -> Iterator[_T]:
    """`items`, adding the time spent producing each to `times.<name>`."""
    it = iter(items)
    while True:
        t0 = time.perf_counter()
        try:
            item = next(it)
        except StopIteration:
            setattr(times, name, getattr(times, name) + time.perf_counter() - t0)
            return
        setattr(times, name, getattr(times, name) + time.perf_counter() - t0)
        yield item


def run_draws(
    scenario: Scenario, plan: DrawPlan, which: range, batch: Batch
) -> list[dict[str, Any]]:
    """The outcomes of draws `which`: a batch (common.simulation.batch) of those that can run;
    a draw whose model error makes a plant that cannot be (or cannot be stepped at dt) fails,
    with its reason, rather than stopping the study."""
    draws = draw_scenarios(scenario, plan, which)
    out: list[dict[str, Any] | None] = [None] * len(draws)
    runnable = []
    for i, d in enumerate(draws):
        try:
            check_types(d.scenario.followers, d.scenario.sea, d.scenario.dt)
        except ScenarioError as exc:
            out[i] = {"converged": False, "settle_time_s": None, "final_error_m": None,
                      "max_error_m": None, "failed": str(exc), **NOT_RUN}
        else:
            runnable.append(i)
    for i in runnable:
        sc = draws[i].scenario
        track = batch.track(sc)
        m = run_metrics(sc, track)
        out[i] = {"converged": m.converged, "settle_time_s": m.settle_time_s,
                  "final_error_m": m.final_error_m, "max_error_m": m.max_error_m, "failed": None,
                  "engine": batch.last_engine, **run_closeness(sc, track)}
    return [r for r in out if r is not None]


def monte_carlo(scenario: Scenario, out: Path, plan: DrawPlan, jobs: int, engine: Engine,
                fail_on_violation: bool = False) -> int:
    draws = draw_scenarios(scenario, plan)
    start = time.perf_counter()
    results = batch_runs(run_draws, (scenario, plan), plan.draws, jobs, engine, "draws")
    wall = time.perf_counter() - start
    settles = [r["settle_time_s"] for r in results if r["converged"]]
    rate = len(settles) / plan.draws
    spread = settle_spread(settles)
    failures = Counter(r["failed"] for r in results if r["failed"])
    closeness = closeness_summary(results, scenario.safety.safety_distance_m)
    doc = {
        "scenario": scenario.name,
        "mode": "monte-carlo",
        "engine": engine,
        "draws": plan.draws,
        "seed": plan.seed,
        "box": None if plan.box is None else asdict(plan.box),
        "keep_poses": plan.box is None,
        "model_error": plan.model_error,
        "current_max": plan.current_max,
        "convergence_rate": rate,
        "failed": sum(failures.values()),
        "settle_time_s": spread,
        "closest_approach": closeness,
        "wall_time_s": wall,
        "runs": [_drawn_run(d, r) for d, r in zip(draws, results, strict=True)],
    }
    atomic_file.write_text(out / "monte_carlo.json", json.dumps(doc, indent=2) + "\n")
    write_monte_carlo_figure(doc, out / MONTE_CARLO_PNG)
    print(
        f"{scenario.name}: {plan.draws} draws ({drawn_text(plan)}), "
        f"{len(settles)} converged ({rate:.0%}) in {wall:.1f} s"
    )
    for reason, n in failures.items():
        print(f"{n} draw{'s' if n > 1 else ''} failed: {reason}")
    if spread:
        print(
            f"settle time: min {spread['min']:.2f} s, median {spread['median']:.2f} s, "
            f"90th percentile {spread['p90']:.2f} s, max {spread['max']:.2f} s"
        )
    print(closeness_line(closeness, plan.draws, "draw"))
    print(f"wrote {out / 'monte_carlo.json'}, {out / MONTE_CARLO_PNG}")
    return verdict_exit(rate == 1.0, any_violates(results), fail_on_violation)


def settle_spread(settles: list[float]) -> dict[str, float] | None:
    """The settle times' min, median, 90th percentile and max; None if none settled."""
    if not settles:
        return None
    return {"min": min(settles), "median": statistics.median(settles),
            "p90": float(np.percentile(settles, 90)), "max": max(settles)}


def drawn_text(plan: DrawPlan) -> str:
    """What the draws change, for the summary: "model error ±30 %, current 0-0.15 m/s,
    scenario poses; seed 0"."""
    parts = []
    if plan.model_error is not None:
        parts.append(f"model error {plus_minus(plan.model_error)}" if plan.model_error
                     else "no model error")
    if plan.current_max is not None:
        parts.append(f"current 0-{plan.current_max:g} m/s")
    parts.append("scenario poses" if plan.box is None else "random poses")
    return f"{', '.join(parts)}; seed {plan.seed}"


def _drawn_run(d: Draw, result: dict[str, Any]) -> dict[str, Any]:
    """A run of monte_carlo.json: what it was drawn (its poses, if drawn; its current and
    plant error, drawn or the scenario's) and its outcome."""
    sea = d.scenario.sea
    poses = {} if d.poses is None else {
        "initial_poses": {str(v): list(p) for v, p in d.poses.items()}
    }
    return {
        **poses,
        "current": current_document(sea.current),
        "plant_error": {"fraction": sea.plant.error, "seed": sea.plant.error_seed},
        **result,
    }
