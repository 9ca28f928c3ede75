"""`flotilla sweep`: the formation under a grid of network conditions and currents, on every core.

The grid's conditions run on the batch engine (launch.studies.batch_pool), as a Monte Carlo's
draws do: compiled where the compiled engine models a condition, interpreted elsewhere, each
condition its own `simulate` run. `--engine lockstep` runs a `flotilla run` fleet of processes
per condition instead.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from flotilla.agents import atomic_file
from flotilla.common.scenario.bounds import FIELDS, SEED
from flotilla.common.scenario.scenario import Scenario, with_network
from flotilla.common.simulation.batch import Batch
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.flags import (
    EXIT_SAFETY_VIOLATION,
    add_fail_on_violation_argument,
    count,
    verdict_exit,
)
from flotilla.launch.inputs.scenario_file import load_scenario, resolve
from flotilla.launch.inputs.sea_flags import check_sea, in_current
from flotilla.launch.results.files import read_record, run_metrics
from flotilla.launch.results.run_dir import (
    SWEEP_FILES,
    TRAJECTORY_CSV,
    add_force_argument,
    claim,
)
from flotilla.launch.results.study_figures import SWEEP_PNG, write_sweep_figure
from flotilla.launch.studies.batch_pool import MAX_JOBS, batch_runs
from flotilla.launch.studies.closeness import (
    any_violates,
    closeness_line,
    closeness_summary,
    run_closeness,
)
from flotilla.launch.studies.progress import Progress


@dataclass(frozen=True)
class Condition:
    delay_ms: float
    loss: float
    jitter_ms: float
    compensate: bool
    current_m_s: float  # the current's speed and where it flows: the scenario's own unless
    towards_deg: float  # swept (--current-speed, --current-towards)


@dataclass(frozen=True)
class Outcome:
    condition: Condition
    settle_time_s: float | None
    final_error_m: float
    max_error_m: float
    converged: bool
    engine: str  # what ran it: compiled or scalar (Batch.last_engine), or lockstep
    # its closest approach, and whether it or its start was closer than the safety distance
    # (launch.studies.closeness)
    closest_m: float | None = None
    closest_pair: str | None = None
    closest_t_s: float | None = None
    violates: bool = False
    start_closest_m: float | None = None
    starts_too_close: bool = False


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sweep",
        help="run the formation over a grid of network conditions and currents",
        description="Run the scenario under every combination of delay, loss, jitter, "
        "compensation and current (lockstep semantics, deterministic, in parallel up to the "
        "cores) and print and write a table (settle time, final and maximum error, converged) "
        "and its heat map, DIR/sweep.png. Exit code 0, 2 bad input, "
        f"{EXIT_SAFETY_VIOLATION} with --fail-on-violation: two vessels of some condition came "
        "closer than the safety distance.",
    )
    p.add_argument("scenario", help="scenario file, or the name of a bundled one")
    p.add_argument("--delay", default="0", metavar="MS,...", help="delays, ms (default 0)")
    p.add_argument("--loss", default="0", metavar="P,...", help="loss probabilities (default 0)")
    p.add_argument(
        "--jitter", default="0", metavar="MS,...", help="uniform jitter widths, ms (default 0)"
    )
    p.add_argument(
        "--compensate",
        default="off",
        metavar="on,off",
        help="with and/or without delay compensation (default off)",
    )
    p.add_argument(
        "--current-speed",
        default=None,
        metavar="S,...",
        help="current speeds, m/s (default: the scenario's [current])",
    )
    p.add_argument(
        "--current-towards",
        default=None,
        metavar="DEG,...",
        help="directions the current flows towards, degrees counter-clockwise from +x "
        "(default: the scenario's [current])",
    )
    p.add_argument(
        "--seed", type=count(0, SEED), default=0, help="seed of the impairments (default 0)"
    )
    p.add_argument(
        "--jobs",
        type=count(1, MAX_JOBS),
        default=os.cpu_count() or 1,
        help="conditions run at once (default: the number of cores)",
    )
    p.add_argument(
        "--engine",
        choices=("compiled", "scalar", "lockstep"),
        default="compiled",
        help="compiled: each condition as `flotilla simulate` runs it, many at a time, "
        "compiled where the compiled engine models it (the default); scalar: interpreted, one "
        "vessel step at a time, as a vessel process runs it (the same numbers); lockstep: one "
        "`flotilla run` fleet of processes per condition (equal to simulate, tested)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default runs/NAME-sweep)"
    )
    add_force_argument(p)
    add_fail_on_violation_argument(p, "any condition")
    p.set_defaults(handler=run)


def _floats(flag: str, text: str, field: str) -> list[float]:
    """Comma-separated values of the scenario field `field`, each within its range."""
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{flag} {text!r}: expected comma-separated numbers") from None
    if not values:
        raise UsageError(f"{flag}: give at least one value")
    for v in values:
        problem = FIELDS[field].problem(v)
        if problem is not None:
            raise UsageError(f"{flag} {problem}")
    return values


def _currents(scenario: Scenario, args: argparse.Namespace) -> tuple[list[float], list[float]]:
    """The current speeds and directions swept (the scenario's own where a flag is left out),
    each speed checked against the vessel types as --current is."""
    own = scenario.sea.current
    speeds = [own.speed_m_s]
    if args.current_speed is not None:
        speeds = _floats("--current-speed", args.current_speed, "current.speed")
        for s in sorted(set(speeds)):
            check_sea(in_current(scenario, s, own.towards_deg), f"--current-speed {s:g}")
    towards = [own.towards_deg]
    if args.current_towards is not None:
        towards = _floats("--current-towards", args.current_towards, "towards_deg")
    return speeds, towards


def _switches(text: str) -> list[bool]:
    out = []
    for x in text.split(","):
        if x.strip() not in ("on", "off"):
            raise UsageError(f"--compensate {text!r}: expected on, off or on,off")
        out.append(x.strip() == "on")
    return out


def condition_scenario(scenario: Scenario, c: Condition, seed: int) -> Scenario:
    """The scenario under condition `c`: what `flotilla simulate` makes of it with the flags
    --delay, --jitter, --loss, --compensate, --net-seed and --current."""
    sc = with_network(scenario, c.delay_ms, c.jitter_ms, c.loss, c.compensate, seed)
    return in_current(sc, c.current_m_s, c.towards_deg)


def run_conditions(
    scenario: Scenario, grid: list[Condition], seed: int, which: range, batch: Batch
) -> list[Outcome]:
    """The outcomes of conditions `which` of the grid, one after another on `batch`."""
    out = []
    for c in (grid[i] for i in which):
        sc = condition_scenario(scenario, c, seed)
        track = batch.track(sc)
        m = run_metrics(sc, track)
        out.append(Outcome(c, m.settle_time_s, m.final_error_m, m.max_error_m, m.converged,
                           batch.last_engine, **run_closeness(sc, track)))
    return out


def _lockstep_all(
    path: Path, scenario: Scenario, grid: list[Condition], seed: int, jobs: int
) -> list[Outcome]:
    """Every condition as a fleet of processes, `jobs` fleets at a time."""
    progress = Progress(len(grid), "conditions")
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_lockstep, path, scenario, c, seed, Path(tmp)) for c in grid]
        for _ in as_completed(futures):
            progress.advance(1)
    progress.close()
    return [f.result() for f in futures]


def _lockstep(path: Path, scenario: Scenario, c: Condition, seed: int, tmp: Path) -> Outcome:
    out = tmp / (f"d{c.delay_ms}-l{c.loss}-j{c.jitter_ms}-c{int(c.compensate)}"
                 f"-s{c.current_m_s}-t{c.towards_deg}")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "flotilla.launch",
            "run",
            str(path),
            "--out",
            str(out),
            "--quiet",
            "--viewer",
            "none",
            "--delay",
            str(c.delay_ms),
            "--loss",
            str(c.loss),
            "--jitter",
            str(c.jitter_ms),
            "--compensate",
            "on" if c.compensate else "off",
            "--net-seed",
            str(seed),
            "--current",
            repr(c.current_m_s),
            repr(c.towards_deg),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=False,
        timeout=3600,
    )
    doc = json.loads((out / "metrics.json").read_text())
    sc = condition_scenario(scenario, c, seed)
    track = read_record(out / TRAJECTORY_CSV, sc.dt, sc.formation.vessels).track
    inf = float("inf")
    return Outcome(
        c,
        doc["settle_time_s"],
        doc["final_error_m"] or inf,
        doc["max_error_m"] or inf,
        doc["converged"],
        "lockstep",
        **run_closeness(sc, track),
    )


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    speeds, towards = _currents(scenario, args)
    grid = [
        Condition(d, lo, j, comp, sp, tw)
        for comp, d, lo, j, sp, tw in itertools.product(
            _switches(args.compensate),
            _floats("--delay", args.delay, "delay_ms"),
            _floats("--loss", args.loss, "loss"),
            _floats("--jitter", args.jitter, "jitter_ms"),
            speeds,
            towards,
        )
    ]
    if args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be at least 1")
    out: Path = args.out or Path("runs") / f"{scenario.name}-sweep"
    claim(out, SWEEP_FILES, args.force)
    start = time.perf_counter()
    jobs = min(args.jobs, len(grid))
    if args.engine == "lockstep":
        outcomes = _lockstep_all(resolve(args.scenario), scenario, grid, args.seed, jobs)
    else:
        outcomes = batch_runs(run_conditions, (scenario, grid, args.seed), len(grid), jobs,
                              args.engine, "conditions")
    wall = time.perf_counter() - start
    table = markdown_table(outcomes)
    print(table)
    print(f"{len(grid)} conditions in {wall:.1f} s, {jobs} at a time ({engines_text(outcomes)})")
    doc = _write(out, scenario, outcomes, args, wall)
    print(closeness_line(doc["closest_approach"], len(grid), "condition"))
    atomic_file.write_text(out / "sweep.md", table + "\n")
    write_sweep_figure(doc, out / SWEEP_PNG)
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.json'}, {out / 'sweep.md'} and "
          f"{out / SWEEP_PNG}")
    return verdict_exit(True, any_violates(doc["conditions"]), args.fail_on_violation)


def engines_text(outcomes: list[Outcome]) -> str:
    """Which engines ran the conditions: "3 compiled, 9 scalar"."""
    ran = Counter(o.engine for o in outcomes)
    return ", ".join(f"{n} {engine}" for engine, n in sorted(ran.items()))


def _mm(x: float | None) -> str:
    if x is None or x == float("inf"):
        return "—"
    return f"{x * 1000:.1f}"


def _closest(o: Outcome) -> str:
    """The closest approach, m, flagged where closer than the safety distance ("0.412 TOO
    CLOSE", "0.312 TOO CLOSE from the start")."""
    if o.closest_m is None:
        return "—"
    flag = " TOO CLOSE" if o.violates else ""
    return f"{o.closest_m:.3f}{flag}{' from the start' if o.starts_too_close else ''}"


def markdown_table(outcomes: list[Outcome]) -> str:
    lines = [
        "| delay (ms) | loss | jitter (ms) | compensation | current (m/s) | towards (deg) "
        "| settle (s) | final (mm) | max (m) | converged | closest (m) | engine |",
        "|---:|---:|---:|:---:|---:|---:|---:|---:|---:|:---:|---:|:---|",
    ]
    for o in outcomes:
        c = o.condition
        settle = "never" if o.settle_time_s is None else f"{o.settle_time_s:.2f}"
        lines.append(
            f"| {c.delay_ms:g} | {c.loss:.0%} | {c.jitter_ms:g} | "
            f"{'on' if c.compensate else 'off'} | {c.current_m_s:g} | {c.towards_deg:g} | "
            f"{settle} | {_mm(o.final_error_m)} | {o.max_error_m:.2f} | "
            f"{'yes' if o.converged else 'no'} | {_closest(o)} | {o.engine} |"
        )
    return "\n".join(lines)


def _row(o: Outcome) -> dict[str, Any]:
    """One condition and its outcome, as sweep.csv and sweep.json hold it."""
    return {**asdict(o.condition), **{k: v for k, v in asdict(o).items() if k != "condition"}}


COLUMNS = (*(f.name for f in fields(Condition)),
           *(f.name for f in fields(Outcome) if f.name != "condition"))


def _write(
    out: Path, scenario: Scenario, outcomes: list[Outcome], args: argparse.Namespace,
    wall: float,
) -> dict[str, Any]:
    """sweep.csv and sweep.json; sweep.json's document, which the figure is drawn from."""
    rows = [_row(o) for o in outcomes]
    with atomic_file.writing(out / "sweep.csv") as partial, partial.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for row in rows:
            w.writerow([row[k] for k in COLUMNS])
    doc = {
        "scenario": scenario.name,
        "engine": args.engine,  # asked for; each condition says what ran it
        "seed": args.seed,
        "tolerance_m": scenario.metrics.tolerance_m,
        "wall_time_s": wall,
        "conditions": rows,
        "closest_approach": closeness_summary(rows, scenario.safety.safety_distance_m),
    }
    atomic_file.write_text(out / "sweep.json", json.dumps(doc, indent=2) + "\n")
    return doc
