"""Benchmark: `flotilla simulate` with its results, at 20, 100 and 1,000 followers.

For each generated fleet (grid formation, binary-tree graph; 20 s, 20 s and 5 s), in a fresh
process each: the stepping alone, then the whole of `flotilla simulate` (trajectory.csv,
metrics.json, recording.rrd). Prints the stepping time (the records included), the results'
time by part (csv, recording, metrics), the cost per vessel-step with and without the results,
the peak RSS of each process and the recording's size; of the metrics, the closest approach
(common/results/proximity.py). Asserts nothing.

    .venv/bin/python benchmarks/bench_results.py [--sizes 20 100 1000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from flotilla.agents.usage import peak_rss_mb
from flotilla.common.scenario.fleets import generate_fleet
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate_steps

DURATIONS = {20: 20.0, 100: 20.0, 1000: 5.0}


def fleet(followers: int, duration: float) -> Scenario:
    data = generate_fleet(followers, "grid", "tree", 3.0, duration, 0)
    return parse_scenario(data, data["name"])


def one(followers: int, duration: float, results: bool) -> dict[str, float]:
    """Run in this process: the stepping alone, or simulate with its results."""
    sc = fleet(followers, duration)
    out: dict[str, float] = {"vessel_steps": len(sc.formation.vessels) * (sc.steps + 1)}
    start = time.perf_counter()
    if results:
        from flotilla.launch.studies.simulate_cmd import simulate_to

        with tempfile.TemporaryDirectory() as tmp:
            t = simulate_to(sc, Path(tmp)).timings
            out["wall"] = time.perf_counter() - start
            out.update(
                stepping=t.stepping,
                csv=t.csv,
                recording=t.recording,
                metrics=t.metrics,
                proximity=t.proximity,
            )
            out["rrd_mb"] = (Path(tmp) / "recording.rrd").stat().st_size / 1e6
    else:
        for _ in simulate_steps(sc):
            pass
        out["wall"] = out["stepping"] = time.perf_counter() - start
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def measure(followers: int, duration: float, results: bool) -> dict[str, float]:
    r = subprocess.run(
        [
            sys.executable,
            __file__,
            "--one",
            str(followers),
            str(duration),
            "results" if results else "stepping",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(r.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=sorted(DURATIONS))
    ap.add_argument("--one", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        n, d, mode = args.one
        print(json.dumps(one(int(n), float(d), mode == "results")))
        return
    print(
        f"{'followers':>9} {'steps':>5} | {'stepping':>8} | {'results':>7} = "
        f"{'csv':>6} {'rrd':>6} {'metrics':>7} ({'closest':>7}) | {'us/vessel-step':>14} "
        f"{'with results':>12} | "
        f"{'peak RSS MB':>11} {'with':>5} | {'rrd MB/vessel-min':>17}"
    )
    for n in args.sizes:
        d = DURATIONS.get(n, 20.0)
        bare, full = measure(n, d, False), measure(n, d, True)
        vs = full["vessel_steps"]
        results = full["csv"] + full["recording"] + full["metrics"]
        vessel_minutes = (n + 1) * d / 60
        print(
            f"{n:>9} {round(d / 0.01):>5} | {full['stepping']:7.2f}s | {results:6.2f}s = "
            f"{full['csv']:5.2f}s {full['recording']:5.2f}s "
            f"{full['metrics']:6.3f}s ({full['proximity']:6.3f}s) | "
            f"{bare['stepping'] / vs * 1e6:14.1f} "
            f"{full['wall'] / vs * 1e6:12.1f} | {bare['peak_rss_mb']:11.0f} "
            f"{full['peak_rss_mb']:5.0f} | {full['rrd_mb'] / vessel_minutes:17.2f}",
            flush=True,
        )
    print(
        "us/vessel-step: the stepping alone, and the whole `flotilla simulate` (start-up, "
        "results) over the same vessel-steps; closest: the closest approach, part of metrics"
    )


if __name__ == "__main__":
    main()
