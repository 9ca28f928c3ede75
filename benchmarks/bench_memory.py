"""Benchmark: the launcher's peak memory after a fleet run, against `flotilla simulate`'s.

For generated fleets (grid formation, binary-tree graph) of 20, 50, 100 and 200 followers, 20 s
each, in lockstep (or --clock realtime), each command in a fresh process of this script, which
reads its own peak RSS (VmHWM, its ru_maxrss) when the command returns:

- `flotilla simulate` of the scenario;
- `flotilla run` of it: the launcher's peak, and its peak when the vessels were done, before it
  gathered their logs (the vessel processes and the observer are its children: not counted);
- `flotilla merge` of the same fleet's logs as its vessels write them (agents.vessel_log,
  from the simulation, which lockstep equals): the launcher's results alone, the same code
  (launch/results/merge.py), at sizes whose processes this machine cannot run (--no-run skips
  the runs).

Prints each peak, their ratios to simulate's, and what the results add per vessel; with the
calibration loop. Asserts nothing.

    .venv/bin/python benchmarks/bench_memory.py [--sizes 20 50 100 200] [--duration 20]
        [--clock lockstep|realtime] [--no-run]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from report import calibration_s

from flotilla.agents.usage import peak_rss_mb

ROOT = Path(__file__).resolve().parents[1]
SIZES = (20, 50, 100, 200)
DURATION_S = 20.0
RUN_TIMEOUT_S = 3600.0


def one(argv: list[str]) -> dict[str, Any]:
    """Run `flotilla ARGV` in this process; its exit code and this process's peak RSS, and for
    `run` the peak before the launcher turned to the results."""
    from flotilla.launch import cli
    from flotilla.launch.fleet import run_cmd

    before: list[float] = []
    merge_run = run_cmd.merge_run

    def timed_merge(*a: Any, **k: Any) -> Any:
        before.append(peak_rss_mb())
        return merge_run(*a, **k)

    run_cmd.merge_run = timed_merge  # type: ignore[assignment]
    started = time.perf_counter()
    rc = cli.main(argv)
    return {
        "rc": rc,
        "wall_s": time.perf_counter() - started,
        "peak_mb": peak_rss_mb(),
        "before_results_mb": before[0] if before else None,
    }


def measure(argv: list[str]) -> dict[str, Any]:
    r = subprocess.run(
        [sys.executable, __file__, "--one", json.dumps(argv)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )
    lines = r.stdout.strip().splitlines()
    if r.returncode != 0 or not lines:
        raise RuntimeError(f"flotilla {' '.join(argv)}: exit {r.returncode}: {r.stderr[-2000:]}")
    out: dict[str, Any] = json.loads(lines[-1])
    out["why"] = (r.stderr.strip().splitlines() or [""])[-1]  # of a run that failed
    return out


def write_logs(scenario: Path, out: Path) -> None:
    """DIR/vessels/<id>.msgs of the scenario's fleet, each as its vessel writes it."""
    from flotilla.agents.vessel_log import VesselLog
    from flotilla.common.simulation.fleet import simulate_steps
    from flotilla.common.wire.messages import encode
    from flotilla.launch.inputs.scenario_file import load_scenario

    sc = load_scenario(str(scenario), check_reference=False)
    logs = {v: VesselLog(out, v) for v in sc.formation.vessels}
    for step in simulate_steps(sc):
        for v, m in step.items():
            logs[v].append(encode(m))
    for log in logs.values():
        log.close()


def size(followers: int, duration: float, clock: str, runs: bool, tmp: Path) -> dict[str, Any]:
    scenario = tmp / f"tree-{followers}.toml"
    subprocess.run(
        [sys.executable, "-m", "flotilla.launch", "generate", str(followers), "--duration",
         str(duration), "--out", str(scenario)],
        cwd=ROOT, check=True, capture_output=True,
    )
    sim = measure(["simulate", str(scenario), "--out", str(tmp / f"sim-{followers}")])
    logs = tmp / f"merge-{followers}"
    subprocess.run([sys.executable, __file__, "--logs", str(scenario), str(logs)], cwd=ROOT,
                   check=True)
    merged = measure(["merge", str(scenario), str(logs)])
    run = None
    if runs:
        run = measure(["run", str(scenario), "--clock", clock, "--viewer", "none", "--quiet",
                       "--out", str(tmp / f"run-{followers}")])
    return {"simulate": sim, "merge": merged, "run": run}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=list(SIZES))
    ap.add_argument("--duration", type=float, default=DURATION_S)
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--no-run", action="store_true", help="simulate and merge only")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--logs", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(json.loads(args.one))))
        return
    if args.logs:
        write_logs(*args.logs)
        return
    print(f"calibration loop: {calibration_s() * 1e3:.0f} ms; `run --clock {args.clock}`; "
          f"{args.duration:g} s runs; peak RSS of each command's own process, MB", flush=True)
    print(f"{'followers':>9} | {'simulate':>8} | {'run':>6} {'before results':>14} "
          f"{'results/vessel':>14} | {'merge':>6} | {'run/sim':>7} {'merge/sim':>9} | "
          f"{'run wall':>8}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            r = size(n, args.duration, args.clock, not args.no_run, Path(tmp))
            sim, merged, run = r["simulate"]["peak_mb"], r["merge"]["peak_mb"], r["run"]
            cells = ["-", "-", "-", "-", "-"]
            failed = ""
            if run is not None:
                before = run["before_results_mb"]
                cells = [
                    f"{run['peak_mb']:.0f}",
                    "-" if before is None else f"{before:.0f}",
                    "-" if before is None else f"{(run['peak_mb'] - before) / (n + 1):.2f}",
                    f"{run['peak_mb'] / sim:.2f}",
                    f"{run['wall_s']:.0f}s",
                ]
                if run["rc"] not in (0, 1):
                    failed = f"  (run exit {run['rc']}: {run['why']})"
            print(
                f"{n:>9} | {sim:8.0f} | {cells[0]:>6} {cells[1]:>14} {cells[2]:>14} | "
                f"{merged:6.0f} | {cells[3]:>7} {merged / sim:9.2f} | {cells[4]:>8}{failed}",
                flush=True,
            )
    print("before results: the launcher's peak when its vessels were done; results/vessel: "
          "what gathering the results added to it, per vessel; merge: `flotilla merge` of "
          "the fleet's logs")


if __name__ == "__main__":
    main()
