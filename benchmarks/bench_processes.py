"""Benchmark: the fleet as OS processes over Zenoh (`flotilla run`, lockstep).

Prints, for the paper's scenario (and the large fleet): lockstep real-time factor, the ratio of
its stepping wall time to `flotilla simulate`'s stepping on either engine (warm: numba's cache
loaded, best of 3), time from launch to the first step of the last vessel, and CPU and peak
memory per vessel process. A vessel process steps the interpreted kernel, so the scalar engine
is its like. Asserts nothing.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import Engine, simulate
from flotilla.launch.cli import compile_cache_dir
from flotilla.launch.inputs.scenario_file import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def lockstep(name: str, out: Path) -> tuple[dict, list[dict], float]:
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "flotilla.launch", "run", name, "--out", str(out), "--quiet"],
        cwd=ROOT,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    total = time.perf_counter() - start
    doc = json.loads((out / "metrics.json").read_text())
    stats = [json.loads(p.read_text()) for p in sorted((out / "vessels").glob("*.json"))]
    return doc, stats, total


def stepping_s(sc: Scenario, engine: Engine) -> float:
    """`simulate`'s stepping, warm: the best of three after a first call (numba's cache)."""
    simulate(sc, engine)
    walls = []
    for _ in range(3):
        t = time.perf_counter()
        simulate(sc, engine)
        walls.append(time.perf_counter() - t)
    return min(walls)


def main(repeats: int = 3) -> None:
    os.environ["NUMBA_CACHE_DIR"] = compile_cache_dir()  # as `flotilla` sets it
    for name in ("paper", "large_fleet"):
        sc = load_scenario(name)
        ref = {engine: stepping_s(sc, engine) for engine in ("scalar", "compiled")}
        runs = []
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(repeats):
                runs.append(lockstep(name, Path(tmp) / str(i)))
        walls = [d["wall_time_s"] for d, _, _ in runs]
        wall = statistics.median(walls)
        first = statistics.median(d["launch_to_first_step_s"] for d, _, _ in runs)
        total = statistics.median(t for _, _, t in runs)
        cpu = statistics.median(s["cpu_s"] for _, st, _ in runs for s in st)
        rss = statistics.median(s["max_rss_mb"] for _, st, _ in runs for s in st)
        print(
            f"{name}: {len(sc.formation.vessels)} processes, {sc.steps} steps (median of {repeats})"
        )
        print(f"  lockstep stepping wall     {wall:8.3f} s  = {sc.duration / wall:6.1f}x real time")
        for engine, ref_wall in ref.items():
            print(
                f"  simulate {engine:<8s} wall  {ref_wall:8.3f} s  -> lockstep / simulate = "
                f"{wall / ref_wall:.2f}"
            )
        print(f"  launch to first step       {first:8.3f} s  (last vessel to start stepping)")
        print(f"  whole `flotilla run`       {total:8.3f} s  (start, run, merge, metrics)")
        print(f"  per vessel process         {cpu:8.3f} s CPU, {rss:.1f} MB peak RSS")


if __name__ == "__main__":
    main()
