"""Run every benchmark and write their figures, with the machine they were measured on, to
BENCHMARKS.md (`make bench`).

Each benchmark runs in its own process and prints its own figures; this keeps their output as
printed, under a header that says what the machine is (cores, CPU, a pure-Python calibration
loop to compare machines by, Python and library versions) and how long each one took. Figures
from a different machine are only comparable through that header. Asserts nothing.

    .venv/bin/python benchmarks/report.py [--out BENCHMARKS.md] [--only reference scale ...]

`--only` runs the benchmarks named and keeps the file's other sections as they were; every
section says when it was measured, at what calibration and load.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# name -> (script and arguments, what it answers)
BENCHES: dict[str, tuple[list[str], str]] = {
    "reference": (["bench_reference.py"], "`simulate`'s real-time factor, one step's cost"),
    "batch": (["bench_batch.py"], "Monte Carlo draws a second against the number of draws"),
    "processes": (["bench_processes.py"], "lockstep against `simulate`, in the same run"),
    "latency": (["bench_latency.py"], "one hop of a state message against bare Zenoh"),
    "scale": (["bench_scale.py"], "realtime fleets of 4 to 100 followers, one process each"),
    "floor": (["bench_floor.py"], "a vessel process's CPU per step against bare Zenoh's"),
    "results": (["bench_results.py"], "`simulate` with its results at 20, 100, 1,000 followers"),
    "memory": (["bench_memory.py"], "the launcher's peak memory after a run, against `simulate`'s"),
    "observer": (["bench_observer.py", "--minutes", "10"], "the observer's cost per message"),
    "soak": (["bench_soak.py"], "ten minutes of realtime: memory and recording over time"),
    "netfaults": (["bench_netfaults.py"], "real network faults between hosts (root: namespaces)"),
    "ros2": (["bench_ros2.py"], "the ROS 2 view and the MCAP export, per vessel-step"),
    "sea": (["bench_sea.py"], "types, currents, model error: the figures of docs/sea.md"),
    "safety": (["bench_safety.py"], "the safety filter's cost, and what it keeps clear"),
}
PACKAGES = ("eclipse-zenoh", "rerun-sdk", "numpy", "scipy", "msgpack", "pyarrow", "numba")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def calibration_s() -> float:
    """Best of five of a fixed pure-Python loop: what one core does for interpreted code."""
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        acc = 0.0
        for i in range(2_000_000):
            acc += i * 0.5
        best = min(best, time.perf_counter() - t)
    return best


def header() -> str:
    versions = []
    for p in PACKAGES:
        try:
            versions.append(f"{p} {metadata.version(p)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{p} (not installed)")
    load = os.getloadavg()
    return "\n".join([
        "# Benchmarks",
        "",
        "Written by `make bench` (benchmarks/report.py); every figure below is the benchmark's",
        "own output, as printed. Compare machines by the calibration loop.",
        "",
        f"- date: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC",
        f"- machine: {os.cpu_count()} cores, {cpu_model()}, {platform.platform()}",
        f"- calibration: 2e6 pure-Python float additions in {calibration_s() * 1e3:.0f} ms "
        "(best of 5)",
        f"- load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}",
        f"- Python {platform.python_version()}; " + ", ".join(versions),
        "",
    ])


def run(name: str) -> str:
    args, what = BENCHES[name]
    # each section carries its own calibration and load: `--only` replaces sections of a file
    # written on another day, and a benchmark's figures compare only through its own
    calibration = calibration_s() * 1e3
    load = os.getloadavg()[0]
    started = time.perf_counter()
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / args[0]), *args[1:]],
                       cwd=ROOT, capture_output=True, text=True)
    took = time.perf_counter() - started
    body = r.stdout.rstrip()
    if r.returncode != 0:
        body += f"\n\n(exit {r.returncode})\n" + r.stderr.rstrip()[-3000:]
    print(f"{name}: {took:.0f} s, exit {r.returncode}", file=sys.stderr)
    return (f"## {name}: {what}\n\n`benchmarks/{' '.join(args)}`, {took:.0f} s; "
            f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, calibration "
            f"{calibration:.0f} ms, load {load:.2f} at its start\n\n```\n{body}\n```\n")


def sections(text: str) -> dict[str, str]:
    """The sections of a BENCHMARKS.md by benchmark name, each from its heading on: a line
    `## NAME: ...` of a benchmark this file knows (a benchmark's own output may hold headings
    of its own, bench_sea's does)."""
    out: dict[str, str] = {}
    name: str | None = None
    for line in text.splitlines(keepends=True):
        head = line[3:].split(":", 1)[0] if line.startswith("## ") else None
        if head in BENCHES:
            name = head
            out[name] = ""
        if name is not None:
            out[name] += line
    return {n: body.rstrip("\n") + "\n" for n, body in out.items()}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "BENCHMARKS.md")
    ap.add_argument("--only", nargs="*", choices=sorted(BENCHES), default=None,
                    help="run these and keep the file's other sections as they are")
    a = ap.parse_args()
    kept = sections(a.out.read_text()) if a.only is not None and a.out.exists() else {}
    fresh = {n: run(n) for n in (a.only if a.only is not None else BENCHES)}
    parts = [header()] + [fresh.get(n) or kept[n] for n in BENCHES if n in fresh or n in kept]
    a.out.write_text("\n".join(parts))
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
