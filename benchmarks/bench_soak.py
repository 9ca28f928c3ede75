"""Benchmark: a long realtime run of the paper's fleet (10 minutes by default).

Samples, every SAMPLE_S, the resident memory of every process of the run (launcher, observer,
each vessel) and the size of the recording, to show whether anything grows with the run's
length: each process's slope, MB per minute by least squares over the samples after the first
WARM_S (buffers and caches filled). Prints figures; asserts nothing.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from flotilla.agents.atomic_file import partial_path
from flotilla.launch.inputs.scenario_file import resolve
from flotilla.launch.inputs.toml_text import to_toml

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_S = 30.0
WARM_S = 60.0


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def main(minutes: float = 10.0) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        data = tomllib.loads(resolve("paper").read_text()) | {"duration": minutes * 60.0}
        path = Path(tmp) / "soak.toml"
        path.write_text(to_toml(data))
        out = Path(tmp) / "run"
        launcher = subprocess.Popen(
            [sys.executable, "-m", "flotilla.launch",
             "run", str(path), "--clock", "realtime", "--viewer",
             "none", "--out", str(out), "--quiet"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        samples: list[dict[str, Any]] = []
        started = time.monotonic()
        while launcher.poll() is None:
            time.sleep(SAMPLE_S)
            pids_file = out / "processes.json"
            if not pids_file.exists():
                continue
            pids = json.loads(pids_file.read_text())
            rec = partial_path(out / "recording.rrd")  # renamed into place when closed
            rss = {n: rss_mb(p) for n, p in pids.items()}
            if all(v is not None for v in rss.values()):
                samples.append({
                    "t_s": round(time.monotonic() - started),
                    "rss_mb": rss,
                    "recording_mb": rec.stat().st_size / 2**20 if rec.exists() else 0.0,
                })
        launcher.communicate()
        doc = json.loads((out / "metrics.json").read_text())
        final_mb = (out / "recording.rrd").stat().st_size / 2**20
    vessels = len(doc["rows_per_vessel"])
    print(f"soak: the paper's fleet in realtime for {minutes:g} min, converged "
          f"{doc['converged']}, final error {doc['final_error_m'] * 1000:.1f} mm, "
          f"deadline misses {doc['deadline_miss_rate']:.3%}")
    per = final_mb / (vessels * minutes)
    print(f"recording: {final_mb:.1f} MB = {per:.2f} MB per vessel-minute")
    names = list(samples[0]["rss_mb"]) if samples else []
    print(f"{'t (s)':>6} {'recording':>10} " + " ".join(f"{n:>9}" for n in names))
    for s in samples:
        print(f"{s['t_s']:>6} {s['recording_mb']:>7.1f} MB "
              + " ".join(f"{s['rss_mb'][n]:>6.1f} MB" for n in names))
    slopes = {
        n: slope_mb_per_min([(s["t_s"], s["rss_mb"][n]) for s in samples if s["t_s"] > WARM_S])
        for n in names
    }
    print(f"{'MB/min':>6} {'':>10} " + " ".join(f"{slopes[n]:>+9.2f}" for n in names)
          + f"  (least squares after the first {WARM_S:.0f} s)")
    return {"minutes": minutes, "vessels": vessels, "converged": doc["converged"],
            "final_error_m": doc["final_error_m"], "deadline_miss_rate": doc["deadline_miss_rate"],
            "recording_mb": final_mb, "samples": samples, "slopes_mb_per_min": slopes}


def slope_mb_per_min(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (s, MB) points, in MB per minute (bench_observer's too)."""
    if len(points) < 3:
        return float("nan")
    t, mb = np.array(points).T
    return float(np.polyfit(t / 60.0, mb, 1)[0])


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
