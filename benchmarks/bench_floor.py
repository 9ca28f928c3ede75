"""Benchmark: what a realtime vessel process costs beside the bare-Zenoh floor, in the same run.

The floor is N + 1 plain zenoh-python processes doing a vessel's Zenoh traffic and nothing
else, on the fleet's own topology (each listens on its endpoint and dials its in-neighbours and
a sink that stands for the observer, common/network/topology.py), on the same staggered
schedule at dt = 0.01 s: each step it takes every sample its in-neighbours' polled ring
subscriptions hold (the payloads copied out, as a vessel does), puts a state payload of a
vessel's size with a vessel's publisher settings, and every tenth step a telemetry batch of ten.
Then the same fleet as `flotilla run --clock realtime --insecure` (plain TCP, as the floor) and
as `flotilla run` (mutual TLS and access control, the default). For each: CPU per step per
vessel process (all its threads, from its first step to its last), median and max, the ratio
to the floor, and the share of steps that ended after their period (the floor's too: where it
misses, the machine itself is past what it can do). Prints figures with the machine's
calibration; asserts nothing.

    .venv/bin/python benchmarks/bench_floor.py [FOLLOWERS ...]   (default 4 50 100)
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SIZES = (4, 50, 100)
DURATION_S = 20.0
DT = 0.01
FLEET = "floor"
TELEMETRY_EVERY = 10  # as agents/realtime.py
INBOX = 64


def payload_size() -> int:
    """The bytes of one step's state put: a batch of one encoded message, diagnostics and all."""
    from flotilla.common.wire.messages import (
        Diagnostics,
        RuntimeInfo,
        StateMessage,
        encode,
        encode_batch,
    )

    v = (0.1234567890123, -1.234567890123, 0.5)
    m = StateMessage(3, 1234, 12.34, time.time(), v, v, v, v, v,
                     Diagnostics(0.5, -0.1, 0.01, 0.02, 0.0, 0.03, "sliding"),
                     RuntimeInfo(0, ((1, 0.002), (2, 0.003)), 1.0 / DT))
    return len(encode_batch([encode(m)]))


def bare_vessel(spec: dict[str, Any]) -> None:
    """One floor process (its own interpreter): the traffic of a vessel, nothing else."""
    import zenoh

    from flotilla.agents import transport
    from flotilla.agents.usage import peak_rss_mb
    from flotilla.common.wire import keys

    opts = transport.ZenohOptions("peer", tuple(spec["listen"]), tuple(spec["connect"]))
    with transport.session_scope(opts) as session:
        state = transport.declare_state_publisher(session, keys.state_key(FLEET, spec["vessel"]))
        telemetry = transport.declare_state_publisher(
            session, keys.telemetry_key(FLEET, spec["vessel"]))
        subs = [session.declare_subscriber(keys.state_key(FLEET, j),
                                           zenoh.handlers.RingChannel(INBOX))
                for j in spec["in_neighbours"]]
        payload = b"x" * spec["payload"]
        batch = b"y" * (spec["payload"] * TELEMETRY_EVERY)
        base = spec["start"] + spec["phase"]
        first_cpu = 0.0
        received = 0
        misses = 0  # steps that ended after their period, as a vessel counts its own
        for k in range(spec["steps"] + 1):
            pause = base + k * DT - time.time()
            if pause > 0:
                time.sleep(pause)
            if k == 0:
                first_cpu = time.process_time()
            for sub in subs:
                while (sample := sub.try_recv()) is not None:
                    sample.payload.to_bytes()
                    received += 1
            state.put(payload)
            if k % TELEMETRY_EVERY == TELEMETRY_EVERY - 1:
                telemetry.put(batch)
            misses += time.time() > base + (k + 1) * DT
        cpu = time.process_time() - first_cpu
    Path(spec["out"]).write_text(json.dumps({
        "vessel": spec["vessel"], "cpu_us_per_step": cpu / (spec["steps"] + 1) * 1e6,
        "received": received, "max_rss_mb": peak_rss_mb(), "misses": misses / (spec["steps"] + 1),
    }))


def sink(spec: dict[str, Any]) -> None:
    """The observer's place: every vessel's telemetry, taken ten times a second."""
    import zenoh

    from flotilla.agents import transport
    from flotilla.common.wire import keys

    opts = transport.ZenohOptions("peer", tuple(spec["listen"]), tuple(spec["connect"]))
    with transport.session_scope(opts) as session:
        sub = session.declare_subscriber(keys.telemetry_key(FLEET, "*"),
                                         zenoh.handlers.RingChannel(100_000))
        end = spec["start"] + (spec["steps"] + 1) * DT + 1.0
        while time.time() < end:
            while sub.try_recv() is not None:
                pass
            time.sleep(0.1)


def floor(followers: int, tmp: Path) -> dict[str, Any]:
    """CPU per step of every floor process, µs, and their share of steps late."""
    from flotilla.agents.transport import free_tcp_ports
    from flotilla.common.network.access import LAUNCHER, OBSERVER
    from flotilla.common.network.placement import one_host
    from flotilla.common.network.schedule import phase
    from flotilla.common.network.topology import topology

    sc = fleet_scenario(followers)
    formation = sc.formation
    ports = free_tcp_ports(3 + len(formation.order))  # distinct, as a launcher draws them
    placement = one_host(formation, ports, "peer", observer=True)
    topo = topology(placement, formation, "peer", tls=False, local=formation.order)
    steps = sc.steps
    start = time.time() + 3.0 + 0.05 * len(formation.order)  # every session open by then
    size = payload_size()
    procs = []
    observer = placement.endpoint(OBSERVER, False)
    sink_spec = {"listen": [observer], "connect": [], "start": start, "steps": steps}
    procs.append(_spawn("sink", sink_spec))
    outs = []
    for v in formation.order:
        s = topo.vessels[v]
        out = tmp / f"floor-{followers}-{v}.json"
        outs.append(out)
        spec = {
            "vessel": v, "listen": list(s.listen),
            # the launcher's endpoint has no one behind it here: dial the rest
            "connect": [c for c in s.connect if c != placement.endpoint(LAUNCHER, False)],
            "in_neighbours": [e.neighbour for e in formation.in_edges.get(v, ())],
            "phase": phase(formation, v, DT, "staggered"), "start": start, "steps": steps,
            "payload": size, "out": str(out),
        }
        procs.append(_spawn("vessel", spec))
    for p in procs:
        p.wait(timeout=sc.duration + 120)
    stats = [json.loads(o.read_text()) for o in outs]
    return {"cpu": [s["cpu_us_per_step"] for s in stats],
            "misses": statistics.mean(s["misses"] for s in stats)}


def _spawn(role: str, spec: dict[str, Any]) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, __file__, f"--{role}", json.dumps(spec)], cwd=ROOT)


def fleet_scenario(followers: int) -> Any:
    from flotilla.common.scenario.fleets import generate_fleet
    from flotilla.common.scenario.parse import parse_scenario
    from flotilla.launch.inputs.scenario_file import load_scenario

    if followers == 4:
        return load_scenario("paper")
    data = generate_fleet(followers, "grid", "tree", 3.0, DURATION_S, 0)
    return parse_scenario(data, data["name"])


def fleet(followers: int, tmp: Path, *flags: str) -> dict[str, Any]:
    """The same fleet as vessel processes: CPU per step of each, µs, and its misses."""
    if followers == 4:
        name = "paper"
    else:
        name = str(tmp / f"tree-{followers}.toml")
        # --force: the secure run takes the file the insecure one made
        subprocess.run([sys.executable, "-m", "flotilla.launch", "generate", str(followers),
                        "--duration", str(DURATION_S), "--out", name, "--force"], cwd=ROOT,
                       check=True, capture_output=True)
    out = tmp / f"run-{followers}-{len(flags)}"
    subprocess.run([sys.executable, "-m", "flotilla.launch", "run", name, "--clock", "realtime",
                    "--viewer", "none", "--out", str(out),
                    "--quiet", "--force", *flags], cwd=ROOT, capture_output=True, timeout=900)
    doc = json.loads((out / "metrics.json").read_text())
    stats = [json.loads(p.read_text()) for p in sorted((out / "vessels").glob("*.json"))]
    steps = doc["steps"] + 1
    return {
        "cpu": [(s["cpu_s"] - s["first_step_cpu_s"]) / steps * 1e6 for s in stats],
        "misses": doc["deadline_miss_rate"],
    }


def main(sizes: tuple[int, ...]) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from report import calibration_s

    cal = calibration_s()
    print(f"calibration {cal * 1000:.0f} ms; the paper's fleet 30 s, trees {DURATION_S:.0f} s, "
          f"at dt {DT} s; state payload {payload_size()} B")
    print("followers | floor us/step (max), misses | insecure us/step (max) x floor, misses "
          "| secure us/step (max) x floor, misses")
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        for n in sizes:
            base = floor(n, tmp)
            plain = fleet(n, tmp, "--insecure")
            secure = fleet(n, tmp)
            f = statistics.median(base["cpu"])

            def col(r: dict[str, Any], f: float = f) -> str:
                m = statistics.median(r["cpu"])
                return (f"{m:6.0f} ({max(r['cpu']):4.0f}) {m / f:4.2f}x {r['misses']:6.2%} "
                        f"= {m / 1e6 / cal:.4f} cal")

            print(f"{n:9d} | {f:6.0f} ({max(base['cpu']):4.0f}) {base['misses']:6.2%} "
                  f"= {f / 1e6 / cal:.4f} cal "
                  f"| {col(plain)} | {col(secure)}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] in ("--vessel", "--sink"):
        (bare_vessel if sys.argv[1] == "--vessel" else sink)(json.loads(sys.argv[2]))
    else:
        main(tuple(int(a) for a in sys.argv[1:]) or SIZES)
