"""Hostile peers on loopback: a publisher flooding a neighbour's key (the follower's rate
limit drops the excess and counts it), forged state messages and presences (rejected by reason
and counted), a forged start time (dropped, the real one is taken)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from flotilla.agents.vessel_log import read_log, read_stats
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.common.simulation.vessels import LeaderStepper
from flotilla.common.wire import keys
from flotilla.common.wire.messages import encode, encode_batch, encode_float
from flotilla.common.wire.presence import Presence, encode_presence
from tests.cli_helpers import ROOT, to_toml
from tests.conftest import scenario_data
from tests.hand_fleet import SUBSCRIBED_WITHIN_S, HandFleet

FLOODER = """
import sys, zenoh
from flotilla.agents import transport
s = transport.open_session(transport.ZenohOptions(connect=(sys.argv[1],)))
pub = s.declare_publisher(sys.argv[2])
payload = b"\\x93not a state message"
while True:
    pub.put(payload)
"""


def run_pair(fleet: HandFleet, flood: bool, duration: float = 4.0) -> dict[str, Any]:
    """Leader and follower 1 of paper.toml in realtime, started by hand; with `flood`, a
    process floods the leader's state key at the follower. The follower's stats."""
    fleet.fleet = "flood"
    fleet.pair(duration)
    timing = ("--clock", "realtime", "--start-at", f"{time.time() + 4.0:.3f}")
    fleet.follower(*timing)
    fleet.leader(*timing)
    if flood:
        fleet.procs.append(subprocess.Popen(
            [sys.executable, "-c", FLOODER, f"tcp/127.0.0.1:{fleet.follower_port}",
             keys.state_key("flood", 0)],
            cwd=ROOT, stderr=subprocess.DEVNULL, text=True,
        ))
    for p in fleet.procs[:2]:
        _, err = p.communicate(timeout=90)
        assert p.returncode == 0, err
    stats = read_stats(fleet.tmp, 1)
    assert stats is not None
    assert len(read_log(fleet.tmp, 1)) == round(duration / 0.01) + 1  # every step, none skipped
    return stats


@pytest.mark.serial
def test_a_flood_on_a_neighbour_key_is_rate_limited_and_counted(hand_fleet: HandFleet) -> None:
    stats = run_pair(hand_fleet, flood=True)
    rejected = stats["links"]["1<-0"]["rejected"]
    # the flood was seen and most of it dropped unread: more than the ring holds in one step
    assert rejected.get("rate", 0) > 400
    assert stats["rejected"] == sum(rejected.values())
    assert stats["fault"] is None


def test_forged_messages_are_rejected_by_reason_and_the_run_equals_the_reference(
    tmp_path: Path, hand_fleet: HandFleet,
) -> None:
    """The issue's forgeries, well-formed, on the leader's key at follower 1 (lockstep, by
    hand): a pose of 1e308, a step of 2**63, a time that is not its step's. Each is rejected
    and counted by reason; the run is the reference's, step for step."""
    hand_fleet.fleet = "forged"
    sc = hand_fleet.pair(duration=2.0)
    real = LeaderStepper(sc).message(0, sc.leader.theta0)
    forged = [real._replace(pose=(1e308, 0.0, 0.0)), real._replace(step=2**63),
              real._replace(step=3, t=7.0)]
    hand_fleet.follower()
    pub = hand_fleet.rogue_publisher(hand_fleet.follower_port, keys.state_key("forged", 0))
    for m in forged:
        pub.put(encode_batch([encode(m)]))
    time.sleep(0.3)
    hand_fleet.leader()
    hand_fleet.finish()
    stats = read_stats(tmp_path, 1)
    assert stats is not None
    assert stats["links"]["1<-0"]["rejected"] == {"position": 1, "future": 1, "time": 1}
    assert stats["bad_messages"] == 3 and stats["rejected"] == 3
    got = [(m.step, m.pose, m.nu) for m in read_log(tmp_path, 1)]
    assert got == [(m.step, m.pose, m.nu) for m in simulate(sc) if m.vessel == 1]


def test_implausible_presences_are_rejected_by_reason_and_the_run_equals_the_reference(
    tmp_path: Path, hand_fleet: HandFleet,
) -> None:
    """The paper's leader with followers 1 and 3 (both follow the leader), their safety filter
    on, so that each senses the other's presence; lockstep, by hand. Forged presences on vessel
    3's presence key at vessel 1, each implausible its own way, are dropped and counted by
    reason, and the run is the reference's, step for step."""
    hand_fleet.fleet = "sensed"
    hand_fleet.pair(duration=2.0)
    data = scenario_data("paper") | {"duration": 2.0}
    data["follower"] = [f for f in data["follower"] if f["id"] in (1, 3)]
    data["safety"] = data["safety"] | {"filter": True}
    assert hand_fleet.path is not None
    hand_fleet.path.write_text(to_toml(data))
    sc = parse_scenario(data, "sensed")
    s = sc.followers[3].initial
    p = Presence(3, 0, 0.0, (s.x, s.y, s.theta), (s.vx, s.vy, s.omega))
    forged = [b"\x93not a presence", encode_presence(p._replace(vessel=5)),
              encode_presence(p._replace(pose=(1e308, 0.0, 0.0))),
              encode_presence(p._replace(nu=(0.0, 1e6, 0.0))),
              encode_presence(p._replace(step=3, t=0.03)),  # not a sensing instant
              encode_presence(p._replace(step=10**9, t=10**7)),  # beyond the run
              encode_presence(p._replace(step=10, t=7.0))]
    hand_fleet.follower()
    pub = hand_fleet.rogue_publisher(hand_fleet.follower_port, keys.presence_key("sensed", 3))
    for payload in forged:
        pub.put(payload)
    time.sleep(0.3)
    leader = f"tcp/127.0.0.1:{hand_fleet.leader_port}"
    hand_fleet.start("vessel", "--id", "3", *hand_fleet.args(), "--connect", leader,
                     "--connect", f"tcp/127.0.0.1:{hand_fleet.follower_port}")
    hand_fleet.leader()
    errs = hand_fleet.finish()
    stats = read_stats(tmp_path, 1)
    assert stats is not None
    assert stats["presence"]["rejected"] == {"3": {
        "malformed": 1, "wrong_vessel": 1, "position": 1, "velocity": 1, "step": 2, "time": 1}}
    assert stats["bad_messages"] == 7 and stats["rejected"] == 7
    assert stats["links"]["1<-0"]["rejected"] == {}  # the state link saw none of it
    ref = simulate(sc, engine="scalar")
    for v in (1, 3):
        got = [(m.step, m.pose, m.nu) for m in read_log(tmp_path, v)]
        assert got == [(m.step, m.pose, m.nu) for m in ref if m.vessel == v], errs
    # vessel 1's first presence went out before vessel 3 was up: 3 asked for it, 1 sent it again
    late = read_stats(tmp_path, 3)
    assert late is not None and stats["presence"]["resent"] >= 1
    assert late["presence"]["received"]["1"] >= sc.steps // 10 + 1


@pytest.mark.serial
def test_a_forged_start_time_is_dropped_and_the_real_one_taken(
    tmp_path: Path, hand_fleet: HandFleet,
) -> None:
    hand_fleet.fleet = "forged"
    hand_fleet.pair(duration=1.0)
    leader = hand_fleet.leader("--clock", "realtime")
    pub = hand_fleet.rogue_publisher(hand_fleet.leader_port, keys.start_key("forged"))
    for forged in (1e300, time.time() + 1e6, time.time() - 3600.0):
        pub.put(encode_float(forged))
        time.sleep(0.2)  # the start subscription keeps only the newest: one at a time
    pub.put(encode_float(time.time() + 0.5))
    err = hand_fleet.finish()[leader.pid]
    assert "dropped a bad start message: start 1e+300 is not within" in err
    stats = read_stats(tmp_path, 0)
    assert stats is not None and stats["bad_messages"] == 3
    assert len(read_log(tmp_path, 0)) == 101



def test_an_ingress_limit_drops_a_flood_before_it_reaches_the_ring() -> None:
    """agents.transport's ingress limit (Zenoh's downsampling, per link and key): a burst of
    2 000 puts on a limited key leaves the subscriber at most one per 1/Hz gone by, the first
    of the burst (Zenoh keeps the oldest of samples that arrive together); the same burst on a
    key without a limit fills the ring. take_payloads takes at most its limit."""
    from flotilla.agents import transport

    port = transport.free_tcp_port()
    limited, free = "flood/0/state", "flood/1/state"
    opts = transport.ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",),
                                  ingress=((limited, 1.0),))
    with transport.session_scope(opts) as victim, transport.session_scope(
        transport.ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",))
    ) as flooder:
        rings = {k: transport.subscribe_latest(victim, k, 64) for k in (limited, free)}
        pubs = {k: transport.declare_state_publisher(flooder, k, block=True) for k in rings}
        deadline = time.monotonic() + SUBSCRIBED_WITHIN_S
        while not all(transport.has_subscribers(p) for p in pubs.values()):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        began = time.monotonic()
        for k, pub in pubs.items():
            for i in range(2000):
                pub.put(f"{k} {i}".encode())
        time.sleep(0.5)
        seconds = time.monotonic() - began
        got = transport.take_payloads(rings[limited])
        assert 1 <= len(got) <= 1 + seconds * 1.0, got
        assert got[0] == f"{limited} 0".encode()
        assert len(transport.take_payloads(rings[free], limit=8)) == 8
        assert len(transport.take_payloads(rings[free])) == 64 - 8


if __name__ == "__main__":  # the figures of docs/messages.md: misses with and without a flood
    import tempfile

    for flood in (False, True):
        with tempfile.TemporaryDirectory() as d:
            pair = HandFleet(Path(d))
            try:
                s = run_pair(pair, flood, duration=10.0)
            finally:
                pair.close()
            print(f"flood={flood}: deadline misses {s['deadline_misses']}, worst overrun "
                  f"{s['worst_overrun_ms']} ms, rejected {s['links']['1<-0']['rejected']}, "
                  f"received {s['received_from']}, cpu {s['cpu_s']} s, threads {s['thread_cpu_s']}")
