"""Benchmark: the observer's work at a realtime fleet's message rate, without Zenoh.

A fleet of N followers is simulated once (20 s) and its messages are replayed, re-stamped
step by step, for as long as asked, the way realtime vessels send them: each vessel a batch of
BATCH steps at a time, with its runtime figures (deadline misses, link ages), and a share of
the batches arriving a batch late. They go through the observer's own Ingest (decode, columns,
logger) every TAKE_EVERY_S of steps, as its main loop does, into a recording written as the
observer writes it. Prints the CPU per message (the whole process, Rerun's threads included,
less the replay's own encoding), the recording's size per vessel-minute as it grows, the RSS
over time and its slope, and the machine's calibration loop (benchmarks/report.py) before and
after. Asserts nothing.

    .venv/bin/python benchmarks/bench_observer.py --followers 100 --minutes 10 [--viewer]

--viewer also streams to a live viewer (a headless `rerun --serve-grpc` on a free port).
"""

from __future__ import annotations

import argparse
import gc
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_soak import slope_mb_per_min
from report import calibration_s

from flotilla.agents.atomic_file import partial_path
from flotilla.agents.transport import free_tcp_port
from flotilla.agents.usage import peak_rss_mb
from flotilla.common.scenario.fleets import generate_fleet
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate_steps
from flotilla.common.wire.messages import RuntimeInfo, StateMessage, encode, encode_batch
from flotilla.launch.viewing.viewer import rerun_executable
from flotilla.observer.process import TAKE_EVERY_S, Ingest
from flotilla.observer.rerun_log import close_recording, open_recording

BATCH = 10  # steps per payload, as realtime vessels send them
LATE = 0.2  # share of batches that arrive one batch late
TEMPLATE_S = 20.0
REPORT_EVERY_S = 60.0
RSS_EVERY_S = 10.0  # simulated seconds between RSS samples
WARM_S = 60.0  # RSS slope: samples after this much of the run (buffers and caches filled)


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def template(scenario: Scenario) -> list[list[StateMessage]]:
    return [list(sent.values()) for sent in simulate_steps(scenario)]


def payloads(
    scenario: Scenario, steps: list[list[StateMessage]], first: int, rng: random.Random
) -> list[bytes]:
    """Every vessel's batch of steps first .. first + BATCH - 1."""
    dt = scenario.dt
    per_vessel: dict[int, list[bytes]] = {}
    for g in range(first, min(first + BATCH, scenario.steps + 1)):
        for m in steps[g % len(steps)]:
            ages = tuple(
                (j, dt + rng.uniform(0.0, 0.002))
                for j in scenario.formation.in_neighbours(m.vessel)
            )
            msg = m._replace(step=g, t=g * dt, runtime=RuntimeInfo(g // 5000, ages, 1.0 / dt))
            per_vessel.setdefault(m.vessel, []).append(encode(msg))
    return [encode_batch(b) for b in per_vessel.values()]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--followers", type=int, default=100)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--viewer", action="store_true", help="stream to a headless gRPC server too")
    args = ap.parse_args()
    calibration_before = calibration_s()
    data = generate_fleet(args.followers, "grid", "tree", 3.0, TEMPLATE_S, 0)
    data["duration"] = args.minutes * 60.0
    scenario = parse_scenario(data, data["name"])
    print(f"simulating the template ({args.followers} followers, {TEMPLATE_S:.0f} s) ...")
    template_data = dict(data, duration=TEMPLATE_S)
    steps = template(parse_scenario(template_data, data["name"]))
    # the template is the replay's, not the observer's: out of the garbage collector's way
    gc.collect()
    gc.freeze()
    server = None
    url = None
    if args.viewer:
        port = free_tcp_port()
        server = subprocess.Popen(
            [
                rerun_executable(),
                "--serve-grpc",
                "--port",
                str(port),
                "--bind",
                "127.0.0.1",
                "--server-memory-limit",
                "200MB",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={"CI": "1"},
        )
        time.sleep(1.0)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
    rng = random.Random(0)
    tick = max(1, round(TAKE_EVERY_S / scenario.dt))  # steps between the observer's takes
    vessels = len(scenario.formation.vessels)
    total_steps = scenario.steps + 1
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rrd = Path(tmp) / "recording.rrd"
            # the observer's CPU: the whole process's, less the replay's encoding (timed on
            # the main thread, which is all it uses); main: the observer's own on that thread
            process0 = time.process_time()
            replay = 0.0
            main_cpu = 0.0
            c0 = time.thread_time()
            logger = open_recording(scenario, rrd, url, footer=False)  # as the observer does
            ingest = Ingest(scenario, logger)
            main_cpu += time.thread_time() - c0  # the observer's start-up
            messages = 0
            late: list[bytes] = []
            next_report, next_rss = REPORT_EVERY_S, RSS_EVERY_S
            rss = [(0.0, rss_mb())]
            print(
                f"{'sim min':>7} {'messages':>10} {'us/msg':>7} {'MB':>8} {'MB/vessel-min':>13}"
                f" {'RSS MB':>7}"
            )
            for first in range(0, total_steps, BATCH):
                c0 = time.thread_time()
                batch = payloads(scenario, steps, first, rng)
                now, later = [], []
                for p in batch:
                    (later if rng.random() < LATE else now).append(p)
                c1 = time.thread_time()
                for p in late + now:
                    ingest.payload(p)
                if (first + BATCH) % tick == 0:
                    ingest.log()
                c2 = time.thread_time()
                replay += c1 - c0
                main_cpu += c2 - c1
                late = later
                messages += vessels * min(BATCH, total_steps - first)
                sim_s = (first + BATCH) * scenario.dt
                if sim_s >= next_rss:
                    rss.append((sim_s, rss_mb()))
                    next_rss += RSS_EVERY_S
                if sim_s >= next_report:
                    size = partial_path(rrd).stat().st_size / 1e6
                    cpu = time.process_time() - process0 - replay
                    print(
                        f"{sim_s / 60:7.1f} {messages:10d} {cpu / messages * 1e6:7.2f} "
                        f"{size:8.1f} {size / (vessels * sim_s / 60):13.3f} {rss_mb():7.0f}",
                        flush=True,
                    )
                    next_report += REPORT_EVERY_S
            c0 = time.thread_time()
            for p in late:
                ingest.payload(p)
            ingest.log()
            close_recording(logger)
            main_cpu += time.thread_time() - c0
            cpu = time.process_time() - process0 - replay
            closed_rss = rss_mb()
            size = rrd.stat().st_size / 1e6
            minutes = vessels * total_steps * scenario.dt / 60
            logged = sum(logger.logged_by_vessel().values())
            per = 1e6 / messages
            print(
                f"done: {logged} of {vessels * total_steps} messages logged, "
                f"{cpu * per:.2f} us CPU per message (main thread {main_cpu * per:.2f}, "
                f"Rerun's threads {(cpu - main_cpu) * per:.2f}), {size:.1f} MB = "
                f"{size / minutes:.3f} MB per vessel-minute"
            )
    finally:
        if server is not None:
            server.terminate()
            server.wait(10)
    warm = [s for s in rss if s[0] > WARM_S]
    peak = peak_rss_mb()
    print(
        f"memory: RSS {rss[0][1]:.0f} MB at the start, {rss[-1][1]:.0f} MB at {rss[-1][0]:.0f} s,"
        f" {closed_rss:.0f} MB closed; after the first {WARM_S:.0f} s "
        f"{slope_mb_per_min(warm):+.2f} MB per simulated minute (least squares over "
        f"{len(warm)} samples, one every {RSS_EVERY_S:.0f} s); peak {peak:.0f} MB"
    )
    calibration_after = calibration_s()
    print(
        f"calibration: 2e6 pure-Python float additions in {calibration_before * 1e3:.0f} ms "
        f"before, {calibration_after * 1e3:.0f} ms after (best of 5, benchmarks/report.py)"
    )


if __name__ == "__main__":
    sys.exit(main())
