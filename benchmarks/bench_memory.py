"""Benchmark: the launcher's peak memory after a fleet run, against `flotilla simulate`'s.

For generated fleets (grid formation, binary-tree graph) of 20, 50, 100 and 200 followers, 20 s
each, in lockstep: the peak RSS of the `flotilla run` launcher process (its own ru_maxrss, not
its children's: the launcher runs in a fresh process of this script, which reads its own
rusage when the command returns), the same process's peak before the results were gathered,
and the peak RSS of `flotilla simulate` of the same scenario (the same way); their ratio, and
the launcher's peak per vessel. The vessel processes and the observer are the launcher's
children: their memory is not counted. Prints a table with the calibration loop; asserts
nothing.

    .venv/bin/python benchmarks/bench_memory.py [--sizes 20 50 100 200] [--duration 20]
        [--clock lockstep|realtime]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from report import calibration_s

ROOT = Path(__file__).resolve().parents[1]
SIZES = (20, 50, 100, 200)
DURATION_S = 20.0
RUN_TIMEOUT_S = 3600.0


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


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


def size(followers: int, duration: float, clock: str, tmp: Path) -> dict[str, Any]:
    scenario = tmp / f"tree-{followers}.toml"
    subprocess.run(
        [sys.executable, "-m", "flotilla.launch", "generate", str(followers), "--duration",
         str(duration), "--out", str(scenario)],
        cwd=ROOT, check=True, capture_output=True,
    )
    sim = measure(["simulate", str(scenario), "--out", str(tmp / f"sim-{followers}")])
    run = measure(["run", str(scenario), "--clock", clock, "--viewer", "none", "--quiet",
                   "--out", str(tmp / f"run-{followers}")])
    return {"followers": followers, "duration": duration, "simulate": sim, "run": run}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=list(SIZES))
    ap.add_argument("--duration", type=float, default=DURATION_S)
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(json.loads(args.one))))
        return
    print(f"calibration loop: {calibration_s() * 1e3:.0f} ms; clock {args.clock}; "
          "peak RSS of the launcher process alone (not its children), MB", flush=True)
    print(f"{'followers':>9} {'steps':>5} | {'simulate':>8} | {'launcher':>8} "
          f"{'before results':>14} | {'ratio':>5} | {'MB/vessel':>9} | {'run wall':>8}",
          flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            r = size(n, args.duration, args.clock, Path(tmp))
            sim, run = r["simulate"], r["run"]
            before = run["before_results_mb"]
            print(
                f"{n:>9} {round(args.duration / 0.01):>5} | {sim['peak_mb']:8.0f} | "
                f"{run['peak_mb']:8.0f} {'-' if before is None else f'{before:.0f}':>14} | "
                f"{run['peak_mb'] / sim['peak_mb']:5.2f} | {run['peak_mb'] / (n + 1):9.2f} | "
                f"{run['wall_s']:7.0f}s"
                + ("" if run["rc"] in (0, 1) else f"  (run exit {run['rc']}: {run['why']})"),
                flush=True,
            )
    print("ratio: the launcher's peak over simulate's; before results: the launcher's peak "
          "when the vessels were done, before it gathered their logs")


if __name__ == "__main__":
    main()
