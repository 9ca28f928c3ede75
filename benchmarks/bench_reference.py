"""Benchmark: real-time factor of the reference simulation (`flotilla simulate`).

Prints figures; asserts nothing. Run with `make bench` or `.venv/bin/python benchmarks/...`.
"""

from __future__ import annotations

import statistics
import time

from common.simulation import simulate
from launch.scenario_file import load_scenario


def main(repeats: int = 5) -> None:
    print(f"{'scenario':>14} {'vessels':>7} {'steps':>6} {'wall (median)':>14} {'x real time':>12}")
    for name in ("paper", "large_fleet"):
        sc = load_scenario(name)
        walls = []
        for _ in range(repeats):
            start = time.perf_counter()
            simulate(sc)
            walls.append(time.perf_counter() - start)
        wall = statistics.median(walls)
        per = wall / (sc.steps * len(sc.formation.vessels)) * 1e6
        print(
            f"{name:>14} {len(sc.formation.vessels):>7} {sc.steps:>6} {wall:>12.3f} s "
            f"{sc.duration / wall:>11.1f}x   ({per:.1f} us per vessel-step)"
        )


if __name__ == "__main__":
    main()
