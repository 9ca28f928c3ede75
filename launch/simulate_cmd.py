"""`flotilla simulate`: the reference simulation of the whole fleet in one process."""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

from common.config import Scenario, with_initial_poses
from common.montecarlo import PoseBox, draw_initial_poses
from common.simulation import simulate
from launch.errors import UsageError
from launch.merge import report
from launch.network_args import add_network_arguments, apply_network_arguments
from launch.results import (
    metrics_document,
    run_metrics,
    write_metrics,
    write_trajectory,
)
from launch.scenario_file import keep_with_run, load_scenario


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help="run the whole fleet in one process (the reference)",
        description="Run the reference simulation: every vessel in one process, stepped in "
        "topological order. Writes DIR/trajectory.csv, DIR/metrics.json and DIR/recording.rrd.",
    )
    p.add_argument("scenario", help="scenario file, or the name of a bundled one (paper, ...)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/NAME)")
    p.add_argument("--plot", action="store_true", help="write DIR/errors.png and DIR/paths.png")
    add_network_arguments(p)
    mc = p.add_argument_group("Monte Carlo")
    mc.add_argument(
        "--monte-carlo",
        type=int,
        metavar="N",
        default=0,
        help="run N draws of random initial poses instead of the scenario's",
    )
    mc.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    mc.add_argument(
        "--box",
        type=float,
        nargs=4,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX"),
        default=(-5.0, 5.0, -5.0, 5.0),
        help="box of initial positions, m",
    )
    mc.add_argument(
        "--heading-range",
        type=float,
        nargs=2,
        metavar=("LO", "HI"),
        default=(-math.pi, math.pi),
        help="range of initial headings, rad",
    )
    mc.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="parallel simulations (default: the number of cores)",
    )
    p.set_defaults(handler=run)


def output_dir(args: argparse.Namespace, scenario: Scenario) -> Path:
    out: Path = args.out or Path("runs") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    return out


def run(args: argparse.Namespace) -> int:
    scenario = apply_network_arguments(load_scenario(args.scenario), args)
    if args.monte_carlo < 0:
        raise UsageError(f"--monte-carlo {args.monte_carlo}: must be a positive count")
    if args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be at least 1")
    if args.monte_carlo:
        try:
            box = PoseBox(*args.box, *args.heading_range)
        except ValueError as exc:
            raise UsageError(f"--box/--heading-range: {exc}") from None
        return monte_carlo(
            scenario, output_dir(args, scenario), box, args.seed, args.monte_carlo, args.jobs
        )
    out = output_dir(args, scenario)
    keep_with_run(args.scenario, out)
    start = time.perf_counter()
    rows = simulate(scenario)
    wall = time.perf_counter() - start
    doc = metrics_document(
        scenario, "reference", run_metrics(scenario, rows), wall, {"complete": True}
    )
    write_trajectory(out / "trajectory.csv", rows)
    write_metrics(out / "metrics.json", doc)
    from launch.rerun_log import write_recording  # rerun is heavy: only where it is used

    write_recording(scenario, rows, out / "recording.rrd")
    report(doc, out, args.plot)
    return 0 if doc["converged"] else 1


def _one_draw(scenario: Scenario) -> dict[str, Any]:
    m = run_metrics(scenario, simulate(scenario))
    return {
        "converged": m.converged,
        "settle_time_s": m.settle_time_s,
        "final_error_m": m.final_error_m,
        "max_error_m": m.max_error_m,
    }


def monte_carlo(
    scenario: Scenario, out: Path, box: PoseBox, seed: int, draws: int, jobs: int
) -> int:
    poses = draw_initial_poses(sorted(scenario.followers), box, seed, draws)
    scenarios = [with_initial_poses(scenario, p) for p in poses]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(jobs, draws)) as pool:
        results = list(pool.map(_one_draw, scenarios))
    wall = time.perf_counter() - start
    settles = [r["settle_time_s"] for r in results if r["converged"]]
    rate = len(settles) / draws
    spread = (
        {"min": min(settles), "median": statistics.median(settles), "max": max(settles)}
        if settles
        else None
    )
    doc = {
        "scenario": scenario.name,
        "mode": "monte-carlo",
        "draws": draws,
        "seed": seed,
        "box": asdict(box),
        "convergence_rate": rate,
        "settle_time_s": spread,
        "wall_time_s": wall,
        "runs": [
            {"initial_poses": {str(v): list(p) for v, p in ps.items()}, **r}
            for ps, r in zip(poses, results, strict=True)
        ],
    }
    (out / "monte_carlo.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(
        f"{scenario.name}: {draws} random initial conditions (seed {seed}), "
        f"{len(settles)} converged ({rate:.0%}) in {wall:.1f} s"
    )
    if spread:
        print(
            f"settle time: min {spread['min']:.2f} s, median {spread['median']:.2f} s, "
            f"max {spread['max']:.2f} s"
        )
    print(f"wrote {out / 'monte_carlo.json'}")
    return 0 if rate == 1.0 else 1
