"""Benchmark: a flooded vessel's deadline misses against the same vessel quiet.

The pair of tests/test_hostile_peers.py (the paper's leader and follower 1, each its own
process, started by hand on loopback, realtime, plain TCP), run in rounds: once quiet, once
while a third process floods the leader's state key at the follower as fast as it can (one
garbage payload per put, in a tight loop: tests/test_hostile_peers.FLOODER, with a counter).
For each run, the follower's deadline misses (steps that ended after their period, and whole
periods late), their rate, its worst overrun, the leader messages it took, what it rejected,
its CPU (all threads, and Zenoh's receiving thread alone), and the flooder's puts a second.
Then, per condition, the misses summed over the rounds and the flooded rate over the quiet.

``--variants`` runs the follower's receiving as it is and as proposed, each a condition of every
round: ``ring8`` (a ring of RATE_BURST per in-neighbour and at most that many samples taken a
step, agents/transport.take_payloads's limit; patched into the follower for the benchmark),
``limit1000`` (Zenoh drops puts beyond 1000 a second per link and key on arrival,
agents/transport.ZenohOptions.ingress, given here through the follower's --config).

On one machine the flooder is no remote host: it takes a core, which the pair's processes
would otherwise have had (``--flooder-nice`` lowers its priority; ``--isolate`` gives it CPU 1
and the pair CPU 0). ``--profile DIR`` also records each flooded follower with py-spy
(``py-spy record --native --threads``, speedscope files; py-spy on PATH or ``--py-spy``): it
samples the Python thread only; Zenoh's receiving thread, where a flood's cost goes, takes
``perf record -g -p PID``.

Prints figures with the machine's calibration and load; asserts nothing.

    .venv/bin/python benchmarks/bench_flood.py [--rounds 3] [--seconds 10]
    .venv/bin/python benchmarks/bench_flood.py --rounds 4 --seconds 20 \
        --variants as-is,ring8,limit1000
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from report import calibration_s  # noqa: E402

from flotilla.agents.vessel_log import read_log, read_stats  # noqa: E402
from flotilla.common.wire import keys  # noqa: E402
from tests.hand_fleet import HandFleet  # noqa: E402

FLEET = "flood"
START_AFTER_S = 4.0  # as tests/test_hostile_peers.run_pair: both processes up, the flood on

# tests/test_hostile_peers.FLOODER, counting its puts: SIGTERM writes the count and exits
FLOODER = """
import os, signal, sys, time
from flotilla.agents import transport
s = transport.open_session(transport.ZenohOptions(connect=(sys.argv[1],)))
pub = s.declare_publisher(sys.argv[2])
payload = b"\\x93not a state message"
n, t0 = 0, time.monotonic()

def done(*_):
    with open(sys.argv[3], "w") as f:
        f.write(f"{n} {time.monotonic() - t0:.3f}")
    os._exit(0)

signal.signal(signal.SIGTERM, done)
while True:
    pub.put(payload)
    n += 1
"""


def _flooder(pair: HandFleet, count_file: Path, nice: int,
             cpus: set[int] | None) -> subprocess.Popen[str]:
    argv = [sys.executable, "-c", FLOODER, f"tcp/127.0.0.1:{pair.follower_port}",
            keys.state_key(FLEET, 0), str(count_file)]

    def setup() -> None:
        if nice:
            os.nice(nice)
        if cpus is not None:
            os.sched_setaffinity(0, cpus)

    return subprocess.Popen(argv, cwd=ROOT, stderr=subprocess.DEVNULL, text=True,
                            preexec_fn=setup)


# the follower with a ring of N per in-neighbour and at most N taken a step: what the proposal
# would make agents/realtime.py do (INBOX_PER_NEIGHBOUR = RATE_BURST, take_payloads(sub,
# RATE_BURST)), patched in for the benchmark only
RING_WRAPPER = """
import sys
import flotilla.agents.realtime as realtime
import flotilla.agents.transport as transport
n = int(sys.argv.pop(1))
realtime.INBOX_PER_NEIGHBOUR = n
take = transport.take_payloads
transport.take_payloads = lambda sub, limit=n: take(sub, limit)
from flotilla.launch.cli import main
sys.exit(main())
"""


def _follower(pair: HandFleet, ring: int, *extra: str) -> subprocess.Popen[str]:
    if not ring:
        return pair.follower(*extra)
    argv = ["vessel", "--id", "1", *pair.args(*extra), "--listen",
            f"tcp/127.0.0.1:{pair.follower_port}", "--connect",
            f"tcp/127.0.0.1:{pair.leader_port}"]
    p = subprocess.Popen([sys.executable, "-c", RING_WRAPPER, str(ring), *argv], cwd=ROOT,
                         stderr=subprocess.PIPE, text=True)
    pair.procs.append(p)
    return p


def _limits_config(path: Path, hz: float) -> Path:
    """A Zenoh config for the follower with an ingress limit on its in-neighbour's state key
    (Zenoh's downsampling, per link)."""
    path.write_text(json.dumps({"downsampling": [{
        "id": "in-state", "flows": ["ingress"], "messages": ["put"],
        "rules": [{"key_expr": keys.state_key(FLEET, 0), "freq": hz}]}]}))
    return path


@dataclass(frozen=True)
class Setting:
    seconds: float
    flooder_nice: int = 0
    isolate: bool = False  # the pair on CPU 0, the flooder on CPU 1
    ingress_hz: float = 0.0  # the follower's ingress limit on the leader's key (0: none)
    ring: int = 0  # the follower's ring per in-neighbour, and the most it takes a step (0: as is)
    profile: Path | None = None
    py_spy: str | None = None


def run(cfg: Setting, flood: bool, tag: str) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as d:
        pair = HandFleet(Path(d), fleet=FLEET)
        flooder = spy = None
        count_file = Path(d) / "flooder.count"
        own = os.sched_getaffinity(0)
        try:
            if cfg.isolate:
                os.sched_setaffinity(0, {0})  # the pair's processes inherit it
            pair.pair(cfg.seconds)
            timing = ("--clock", "realtime", "--start-at", f"{time.time() + START_AFTER_S:.3f}")
            limits = (("--config", str(_limits_config(Path(d) / "limits.json5", cfg.ingress_hz)))
                      if cfg.ingress_hz else ())
            follower = _follower(pair, cfg.ring, *timing, *limits)
            pair.leader(*timing)
            os.sched_setaffinity(0, own)
            if flood:
                flooder = _flooder(pair, count_file, cfg.flooder_nice,
                                   {1} if cfg.isolate else None)
            if cfg.profile is not None and cfg.py_spy is not None and flood:
                cfg.profile.mkdir(parents=True, exist_ok=True)
                spy = subprocess.Popen(
                    [cfg.py_spy, "record", "--native", "--threads", "--rate", "200", "--format",
                     "speedscope", "--output", str(cfg.profile / f"{tag}.speedscope.json"),
                     "--pid", str(follower.pid), "--duration",
                     f"{START_AFTER_S + cfg.seconds:.0f}"],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for p in pair.procs[:2]:
                _, err = p.communicate(timeout=cfg.seconds + 90)
                if p.returncode != 0:
                    raise RuntimeError(f"pid {p.pid} exited {p.returncode}: {err[-800:]}")
            puts, flood_s = 0, 0.0
            if flooder is not None:
                flooder.send_signal(signal.SIGTERM)
                flooder.wait(10)
                if count_file.exists():
                    n, s = count_file.read_text().split()
                    puts, flood_s = int(n), float(s)
            if spy is not None:
                spy.wait(60)
            stats = read_stats(Path(d), 1)
            assert stats is not None
            steps = len(read_log(Path(d), 1))
        finally:
            os.sched_setaffinity(0, own)
            for p in (flooder, spy):
                if p is not None and p.poll() is None:
                    p.kill()
                    p.wait()
            pair.close()
    link = stats["links"]["1<-0"]
    return {
        "flood": flood,
        "steps": steps,
        "misses": stats["deadline_misses"],
        "late": stats["late_steps"],
        "worst_ms": stats["worst_overrun_ms"],
        "taken": stats["received_from"].get("0", 0),
        "rejected": link["rejected"],
        "cpu_s": stats["cpu_s"],
        "rx_s": stats["thread_cpu_s"].get("rx-0", 0.0),
        "python_s": stats["thread_cpu_s"].get("python", 0.0),
        "flood_per_s": round(puts / flood_s) if flood_s else 0,
    }


VARIANTS = {
    "as-is": {},
    "ring8": {"ring": 8},  # a ring of RATE_BURST, at most that many taken a step
    "limit1000": {"ingress_hz": 1000.0},  # Zenoh drops puts beyond 1000 a second per link
    "ring8+limit1000": {"ring": 8, "ingress_hz": 1000.0},
}


def _name(flood: bool, variant: str) -> str:
    return f"{'flooded' if flood else 'quiet'}, {variant}"


def _line(name: str, r: dict[str, Any]) -> str:
    rate = 1000.0 * r["misses"] / max(1, r["steps"])
    return (f"  {name}: misses {r['misses']} ({rate:.1f} per 1000 steps, late {r['late']}), "
            f"worst overrun {r['worst_ms']} ms, leader messages taken {r['taken']}, rejected "
            f"{r['rejected']}, cpu {r['cpu_s']} s (python {r['python_s']}, zenoh rx "
            f"{r['rx_s']}), flooder {r['flood_per_s']} puts/s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="runs of each condition")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--flooder-nice", type=int, default=0,
                    help="the flooder's niceness (0: the pair's own priority)")
    ap.add_argument("--isolate", action="store_true",
                    help="the pair on CPU 0 and the flooder on CPU 1, as a flooder on another "
                    "host takes none of the pair's CPU")
    ap.add_argument("--variants", default="as-is", metavar="NAME[,NAME...]",
                    help=f"the follower's receiving, each a condition: {', '.join(VARIANTS)}")
    ap.add_argument("--profile", type=Path, default=None, metavar="DIR",
                    help="py-spy record the flooded follower into DIR")
    ap.add_argument("--py-spy", default=shutil.which("py-spy"), help="the py-spy binary")
    a = ap.parse_args()
    variants = a.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}: {', '.join(VARIANTS)}")
    cfgs = {v: Setting(a.seconds, a.flooder_nice, a.isolate, profile=a.profile,
                       py_spy=a.py_spy, **VARIANTS[v]) for v in variants}
    cal = calibration_s()
    print(f"calibration loop {cal * 1e3:.0f} ms, {os.cpu_count()} cores, load "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}, niceness {os.nice(0)}; follower 1 "
          f"of paper.toml, {a.seconds:g} s realtime runs, flooder nice +{a.flooder_nice}"
          f"{', the pair on CPU 0 and the flooder on CPU 1' if a.isolate else ''}", flush=True)
    conditions = [(flood, v) for v in variants for flood in (False, True)]
    rows: dict[tuple[bool, str], list[dict[str, Any]]] = {c: [] for c in conditions}
    for i in range(a.rounds):
        print(f"round {i + 1}:", flush=True)
        for flood, v in conditions:
            try:
                r = run(cfgs[v], flood, f"flooded-{v}-{i + 1}")
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                print(f"  {_name(flood, v)}: failed: {exc}", flush=True)
                continue
            rows[flood, v].append(r)
            print(_line(_name(flood, v), r), flush=True)
    rates = {}
    for (flood, v), rs in rows.items():
        misses, steps = sum(r["misses"] for r in rs), sum(r["steps"] for r in rs)
        rates[flood, v] = 1000.0 * misses / max(1, steps)
        print(f"{_name(flood, v)}: {misses} misses in {steps} steps "
              f"({rates[flood, v]:.2f} per 1000), per run {[r['misses'] for r in rs]}, "
              f"zenoh rx {sum(r['rx_s'] for r in rs):.2f} s, leader messages taken "
              f"{sum(r['taken'] for r in rs)}")
    base = rates.get((False, variants[0]), 0.0)
    quiet = sum(rates[False, v] for v in variants) / len(variants)
    for v in variants:
        flooded = rates[True, v]
        print(f"{_name(True, v)}: {flooded:.2f} per 1000 against the quiet runs' "
              f"{quiet:.2f} (all variants; {variants[0]}'s {base:.2f}): "
              f"{flooded / quiet if quiet else float('inf'):.2f} times")
    print(f"load now {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
