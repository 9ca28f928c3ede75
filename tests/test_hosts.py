"""One fleet across hosts, on real network stacks: every vessel on a host of its own (a network
namespace of tests/netlab.py), each host's `flotilla run --hosts FILE --host NAME` started in
its namespace, Zenoh over TLS between their addresses, and real faults on their links (packets
dropped, held, cut, throttled, partitioned by the kernel, never by Flotilla).

The in-process impairments (tests/test_faults.py) are the deterministic way to test a law
under delay and loss; these are what Zenoh itself does with a bad link: TCP retransmission,
head-of-line blocking, session leases, reconnection. The figures of docs/real-links.md's table come
from benchmarks/bench_netfaults.py, with the same harness (tests/fleet_lab.py).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.cli_helpers import flotilla, variant
from tests.fleet_lab import CASES, LabFleet, Outcome, host_name, run_case
from tests.netlab import Lab, lab_or_skip

pytestmark = pytest.mark.serial  # on the wall clock: one at a time (conftest.py)

VESSELS = [0, 1, 2, 3, 4]  # the paper's fleet


@pytest.fixture
def lab() -> Iterator[Lab]:
    with lab_or_skip([host_name(v) for v in VESSELS]) as lab:
        yield lab


def _case(lab: Lab, tmp: Path, name: str, **changes: Any) -> Outcome:
    outcome = run_case(lab, tmp, dataclasses.replace(CASES[name], **changes))
    print(f"{name}: {outcome.row()}")
    return outcome


@pytest.mark.parametrize("zenoh", ["peer", "router"])
def test_lockstep_across_hosts_equals_simulate(lab: Lab, tmp_path: Path, zenoh: str) -> None:
    """Peer: the graph's links cross the hosts; router: every vessel a client of the router on
    the coordinator, which the other hosts wait for."""
    scenario = variant(tmp_path, "paper", duration=4.0)
    fleet = LabFleet(lab, scenario, VESSELS, tmp_path / "run", clock="lockstep", zenoh=zenoh)
    fleet.start()
    codes = fleet.wait(timeout=120)
    assert all(c == 0 for c in codes.values()), f"{codes}\n{fleet.logs()}"
    m = fleet.merge()
    assert m["complete"]
    ref = tmp_path / "sim"
    r = flotilla("simulate", str(scenario), "--out", str(ref))
    assert r.returncode in (0, 1), r.stderr
    got = np.genfromtxt(fleet.out(0) / "trajectory.csv", delimiter=",", names=True)
    want = np.genfromtxt(ref / "trajectory.csv", delimiter=",", names=True)
    assert len(got) == len(want)
    for col in ("x", "y", "theta", "vx", "vy", "omega", "tau1", "tau2"):
        np.testing.assert_allclose(got[col], want[col], rtol=0, atol=1e-9, err_msg=col)


@pytest.mark.parametrize(
    "name",
    [
        "loss 10 % both ways at host 1, TCP tuned",
        "loss 30 % into host 1, TCP tuned, compensation on, lost after 1 s",
    ],
)
def test_packet_loss_on_a_host_s_link(lab: Lab, tmp_path: Path, name: str) -> None:
    """Packets to (and from) vessel 1's host lost on the wire from t = 1 s, set up for a lossy
    link as docs/real-links.md advises: TCP retransmits, so nothing is lost to the law, only late,
    and the fleet converges. (Untuned it may not, and at 30 % with TCP tuned alone it hovers about
    the tolerance: docs/real-links.md's table.)"""
    o = _case(lab, tmp_path, name)
    assert o.converged, o.row()
    assert o.metrics["neighbours"]["1"]["links"]["1<-0"]["lost"] < 0.05 * o.metrics["steps"]
    # the lossy link's messages are older in the tail than a clean link's
    assert o.age()["p99_ms"] > o.age((3, 0))["p99_ms"], o.metrics["links"]


def test_over_quic_no_state_waits_for_a_lost_packet(lab: Lab, tmp_path: Path) -> None:
    """30 % of the packets lost both ways at vessel 1's host, on a fleet file's default link
    (QUIC, the state streams in its datagrams): what is lost stays lost, and what arrives is
    as fresh as on a clean link. Over TCP the same loss makes the same link's messages
    seconds old (docs/real-links.md's table). 12 s of the benchmark's 30 s row: ages only."""
    o = _case(lab, tmp_path, "loss 30 % both ways at host 1", duration=12.0)
    assert o.case.link is None  # the default: QUIC
    link = o.metrics["neighbours"]["1"]["links"]["1<-0"]
    steps = o.metrics["steps"]
    # about 30 % of the 11 s under loss never came; nothing held the rest back
    assert 0.55 * steps < link["received"] < 0.92 * steps, link
    assert o.age()["p50_ms"] < 20 and o.age()["p99_ms"] < 250, o.metrics["links"]
    assert o.age((3, 0))["p99_ms"] < 20, o.metrics["links"]  # a clean link is untouched


def test_a_fixed_delay_agrees_with_the_in_process_delay(lab: Lab, tmp_path: Path) -> None:
    """100 ms on the link 0 -> 1, held by the kernel (NFQUEUE) or in vessel 1's own inbox
    (`[[network.link]]`), with delay compensation: the law sees the same ages, and the fleet
    settles alike. The real run is also the lab's baseline: every link but the delayed one takes
    a few ms across the bridge, as on loopback."""
    # 15 s of the benchmark's 20 s rows: both settle by 11 s
    real = _case(lab, tmp_path / "real", "delay 100 ms 0->1, real, compensation on",
                 duration=15.0)
    ours = _case(lab, tmp_path / "ours", "delay 100 ms 0->1, in-process, compensation on",
                 duration=15.0)
    for o in (real, ours):
        assert o.converged, o.row()
        assert 95 < o.age()["p50_ms"] < 130, o.metrics["links"]
        assert o.age((3, 0))["p50_ms"] < 20, o.metrics["links"]  # not delayed
    assert abs(real.age()["p50_ms"] - ours.age()["p50_ms"]) < 10
    assert abs(real.metrics["settle_time_s"] - ours.metrics["settle_time_s"]) < 2.0
    undelayed = {k: a for k, a in real.metrics["links"].items() if k != "1<-0"}
    assert undelayed and all(a["p50_ms"] < 20 for a in undelayed.values()), undelayed


def test_a_3_s_cut_within_the_lease_recovers(lab: Lab, tmp_path: Path) -> None:
    """Vessel 1's cable out for 3 s: Zenoh's sessions (lease 10 s) survive, TCP delivers what
    was queued, and 1 and its follower 2 are fresh again at once."""
    o = _case(lab, tmp_path, "cut host 1 for 3 s, TCP")
    assert o.converged, o.row()
    assert o.recovered_s is not None and o.recovered_s < 2.0, o.row()


def test_a_cut_longer_than_the_lease_reconnects(lab: Lab, tmp_path: Path) -> None:
    """With a 2 s lease, a 5 s cut closes the sessions on both sides; the followers' connectors
    dial again, and the fleet recovers once the link is back."""
    o = _case(lab, tmp_path, "cut host 1 for 5 s, lease 2 s, TCP")
    assert o.converged, o.row()
    # the sessions did close: what was queued during the cut never came (a surviving session
    # delivers it when the cable is back, some 5 s old, as the 3 s cut's does)
    assert o.age()["max_ms"] < 3000, o.row()
    # Zenoh redials at most every 2 s (agents/transport.py CONNECT_RETRY), then a TLS handshake
    assert o.recovered_s is not None and o.recovered_s < 4.0, o.row()


def test_a_thin_link_ages_the_messages(lab: Lab, tmp_path: Path) -> None:
    """The leader's host sends through a 160 kbit/s tbf, less than its state streams need: the
    queue fills and its links' messages age, while the other links' do not."""
    # ages only: 10 s of the benchmark's 20 s row are enough to see them
    o = _case(lab, tmp_path, "leader's host at 160 kbit/s, TCP", duration=10.0)
    assert o.age()["p50_ms"] > 20, o.metrics["links"]
    assert o.age((4, 2))["p50_ms"] < 20, o.metrics["links"]


def test_a_partition_heals(lab: Lab, tmp_path: Path) -> None:
    """{0, 1} and {2, 3, 4} cannot reach each other for 3 s: 2 loses 1 and 3 loses the leader;
    after the heal they are fresh again and the fleet converges."""
    o = _case(lab, tmp_path, "partition {0,1} | {2,3,4} for 3 s, TCP")
    assert o.converged, o.row()
    assert o.recovered_s is not None and o.recovered_s < 2.0, o.row()
