"""Benchmark: the batch engine behind `flotilla simulate --monte-carlo` (common.simulation.batch).

For the paper's fleet (5 vessels, 30 s, 3,001 steps a draw), as a user runs it (the whole
command, a fresh process, both cores): the wall time and the throughput against the number of
draws, compiled; the same for a few draws interpreted (`--engine scalar`), whose per-draw
results must equal the compiled ones. Every time is also given in units of the calibration
loop (benchmarks/report.py), so that machines compare. Asserts nothing.

    .venv/bin/python benchmarks/bench_batch.py [--sizes 1 10 100 1000 10000] [--scalar 20]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from report import calibration_s

ROOT = Path(__file__).resolve().parents[1]
FLOTILLA = str(Path(sys.executable).parent / "flotilla")
VESSELS, STEPS = 5, 3001  # the paper's fleet, 30 s at 0.01 s


def monte_carlo(draws: int, engine: str, out: Path) -> tuple[float, dict[str, object]]:
    """The command's wall time and its monte_carlo.json."""
    start = time.perf_counter()
    subprocess.run(
        [FLOTILLA, "simulate", "paper", "--monte-carlo", str(draws), "--engine", engine,
         "--out", str(out), "--force"],
        check=False, capture_output=True, cwd=ROOT,
    )
    wall = time.perf_counter() - start
    return wall, json.loads((out / "monte_carlo.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[1, 10, 100, 1000, 10000])
    ap.add_argument("--scalar", type=int, default=20, help="draws run interpreted too")
    args = ap.parse_args()
    cal = calibration_s()
    print(f"calibration loop: {cal * 1e3:.0f} ms (times below also in units of it)")
    with tempfile.TemporaryDirectory() as tmp:
        monte_carlo(1, "compiled", Path(tmp) / "warm")  # numba's cache, if this is the first
        print(f"\n{'draws':>6} | {'wall':>8} {'(cal)':>7} | {'draws/s':>8} | "
              f"{'vessel-steps/s':>14} | {'study alone':>11}")
        runs: dict[int, dict[str, object]] = {}
        for n in args.sizes:
            wall, doc = monte_carlo(n, "compiled", Path(tmp) / f"c{n}")
            runs[n] = doc
            study = float(doc["wall_time_s"])  # type: ignore[arg-type]
            print(f"{n:>6} | {wall:7.2f}s {wall / cal:7.0f} | {n / wall:8.1f} | "
                  f"{n * VESSELS * STEPS / wall:14,.0f} | {study:10.2f}s", flush=True)
        n = args.scalar
        wall, doc = monte_carlo(n, "scalar", Path(tmp) / "s")
        print(f"\n--engine scalar, {n} draws: {wall:.2f} s ({wall / cal:.0f} cal), "
              f"{n / wall:.2f} draws/s, {n * VESSELS * STEPS / wall:,.0f} vessel-steps/s")
        compiled = runs.get(n) or monte_carlo(n, "compiled", Path(tmp) / "cs")[1]
        def outcome(runs: object) -> list[dict[str, object]]:
            return [{k: v for k, v in r.items() if k != "engine"} for r in runs]  # type: ignore[attr-defined]

        same = outcome(compiled["runs"]) == outcome(doc["runs"])
        print(f"  its {n} draws' results equal the compiled engine's: {same}")
        if 1000 in runs:
            w = float(runs[1000]["wall_time_s"])  # type: ignore[arg-type]
            print(f"  1,000 draws: compiled {w:.2f} s; interpreted, at its rate, about "
                  f"{1000 / (n / wall):.0f} s ({1000 / (n / wall) / w:.0f}x)")


if __name__ == "__main__":
    main()
