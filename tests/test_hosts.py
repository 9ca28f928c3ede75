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
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla.common.mission.commands import Formation, parse_records
from flotilla.common.mission.replay import commanded
from flotilla.common.results.metrics import edge_series
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.inputs.toml_text import to_toml
from flotilla.launch.results.files import read_trajectory
from tests.cli_helpers import flotilla, variant
from tests.conftest import scenario_data
from tests.fleet_lab import (
    CASES,
    MIXED_OFFSETS_MS,
    LabFleet,
    Outcome,
    at,
    host_name,
    mixed_clock_case,
    run_case,
)
from tests.lab_attacks import FORGERIES, STOLEN, RouterRun, rate_cuts, run_router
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


def test_packet_loss_on_a_host_s_link(lab: Lab, tmp_path: Path) -> None:
    """30 % of the packets into vessel 1's host lost on the wire from t = 1 s, over TCP set up
    for a lossy link as docs/real-links.md advises: TCP retransmits, so nothing is lost to the
    law, only late, and the fleet converges. (Untuned it may not, and at 30 % with TCP tuned
    alone it hovers about the tolerance: docs/real-links.md's table, whose 10 % rows
    bench_netfaults.py measures.)"""
    o = _case(lab, tmp_path, "loss 30 % into host 1, TCP tuned, compensation on, lost after 1 s")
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
    # a clean link is untouched but for the send rate's slow start: its first 1.5 s from 8 Hz
    # (common.link.send_rate) are the oldest of its messages
    clean = o.age((3, 0))
    assert clean["p50_ms"] < 20 and clean["p99_ms"] < 150, o.metrics["links"]


def test_a_fixed_delay_agrees_with_the_in_process_delay(lab: Lab, tmp_path: Path) -> None:
    """100 ms on the link 0 -> 1, held by the kernel (NFQUEUE), with delay compensation: vessel
    1 sees its leader's messages 100 ms old, and the fleet settles as `flotilla simulate` has it
    settle under the same delay held in vessel 1's own inbox (`[[network.link]]`, the
    deterministic in-process impairment, which tests/test_faults.py checks equal in lockstep
    processes). The real run is also the lab's baseline: every link but the delayed one takes a
    few ms across the bridge, as on loopback."""
    # 15 s of the benchmark's 20 s rows: both settle by 11 s
    real = _case(lab, tmp_path / "real", "delay 100 ms 0->1, real, compensation on",
                 duration=15.0)
    assert real.converged, real.row()
    assert 95 < real.age()["p50_ms"] < 130, real.metrics["links"]
    undelayed = {k: a for k, a in real.metrics["links"].items() if k != "1<-0"}
    assert undelayed and all(a["p50_ms"] < 20 for a in undelayed.values()), undelayed
    ours = CASES["delay 100 ms 0->1, in-process, compensation on"]
    scenario = variant(tmp_path, "paper", duration=15.0,
                       network={"compensate": False, **ours.network},
                       controller=scenario_data("paper")["controller"] | ours.controller)
    r = flotilla("simulate", str(scenario), "--out", str(tmp_path / "ours"), timeout=300)
    assert r.returncode == 0, r.stderr
    reference = json.loads((tmp_path / "ours" / "metrics.json").read_text())
    print("settle: real", real.metrics["settle_time_s"], "in-process", reference["settle_time_s"])
    assert abs(real.metrics["settle_time_s"] - reference["settle_time_s"]) < 2.0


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


def test_a_link_thinner_than_the_state_streams_is_fitted(lab: Lab, tmp_path: Path) -> None:
    """64 kbit/s out of every host, a third of what the leader's two streams take at 100 Hz:
    each sender lowers its rate to what its links carry (common.link.send_rate), the receivers
    predict it between messages, and the fleet converges under 2 cm (settled by 14 s of the
    row's 30; the final error is the largest of the last 5 s)."""
    o = _case(lab, tmp_path, "every host at 64 kbit/s")
    # a link silent for seconds (one of them stalled, as a send rate grown before its reports
    # once had it) shows in its longest silence
    silences = {k: (a.get("longest_silence_s"), a.get("missing"))
                for k, a in o.metrics["links"].items()}
    assert o.converged and o.metrics["final_error_m"] < 0.02, (o.row(), silences)
    for link in ("1<-0", "3<-0"):
        a = o.metrics["links"][link]
        # the leader's two copies fit the 64 kbit/s with room for the rest (ACKs, progress)
        assert a["rate_hz"] < 30 and 2 * a["on_air_kbit_s"] < 64, a
        # a queue kept short loses little: 10-15 % on a quiet machine, up to 27 % seen under
        # the suite's load; the same two streams unfitted (about 130 kbit/s each on the air at
        # 100 Hz) would lose three quarters
        assert a["missing"] < a["sent"] / 3, a
        assert a["p50_ms"] < 500, a  # not the seconds a full queue holds


def test_a_partition_heals(lab: Lab, tmp_path: Path) -> None:
    """{0, 1} and {2, 3, 4} cannot reach each other for 3 s: 2 loses 1 and 3 loses the leader;
    after the heal they are fresh again and the fleet converges."""
    o = _case(lab, tmp_path, "partition {0,1} | {2,3,4} for 3 s, TCP")
    assert o.converged, o.row()
    assert o.recovered_s is not None and o.recovered_s < 2.0, o.row()


# the paper's slots, each 0.5 m outward in x and y, over 4 s: on the paper's circle, back under
# 1 cm some 5 s after it takes effect (flotilla simulate of the same command, scripted)
WIDER = {1: (3.5, 3.5), 2: (-3.5, 3.5), 3: (-3.5, -3.5), 4: (3.5, -3.5)}
COMMAND_AT_S = 10.0
CLOCKS_RUN_S = 25.0


def test_skewed_clocks_are_corrected_and_an_operator_on_another_host_commands_the_fleet(
        lab: Lab, tmp_path: Path) -> None:
    """Hosts 1 and 2 50 ms off the coordinator's clock, 3 and 4 500 ms off (libfaketime,
    tests/netlab.Lab.skew_clock; tests/fleet_lab.MIXED_OFFSETS_MS), every one more than the
    25 ms the schedule tolerates uncorrected: each vessel measures its host's offset within
    1 ms and steps on the coordinator's clock (the correction goes as far as
    common.network.clock.MAX_CORRECTION_S), the coordinator's launcher warns of each as the run
    starts and the summary again, next to no message is rejected as from the future, and the
    fleet converges, its error never beyond where it starts.

    And the fleet is commanded across the hosts: `flotilla command FLEET_FILE --scenario S
    --keys KEYS/operator formation FILE`, run 10 s in on a lab host as an operator's laptop on
    the fleet's network would (vessel 2's, whose launcher has nothing to do with it): accepted
    with its step; the leader's commands.jsonl on its own host holds it at that step; and every
    follower took it up from the announcement over its own link: over the last 3 s every edge
    is under 2 cm of the commanded slots, and 0.5 m or more from the old ones."""
    box = tmp_path / "box.toml"
    box.write_text(to_toml({"duration_s": 4.0,
                            "slots": {str(v): list(xy) for v, xy in WIDER.items()}}))
    answered: list[Any] = []

    def command(fleet: LabFleet, t0: float, log: dict[str, float]) -> None:
        at(t0, COMMAND_AT_S)
        answered.append(fleet.lab.run(host_name(2), [
            sys.executable, "-m", "flotilla.launch", "command", str(fleet.fleet_file),
            "--scenario", str(fleet.scenario), "--keys", str(fleet.keys / "operator"),
            "formation", str(box)], check=False, timeout=60))

    o = run_case(lab, tmp_path, mixed_clock_case(CLOCKS_RUN_S, command))
    print(o.row())
    clocks = o.metrics["clocks"]["vessels"]
    assert set(clocks) == {str(v) for v in VESSELS}, clocks
    for v, c in clocks.items():
        truth = -MIXED_OFFSETS_MS[int(v)]  # the coordinator's clock minus the vessel's host's
        assert c["exchanges"] >= 20 and c["bad_replies"] == 0, (v, c)
        assert abs(c["offset_ms"] - truth) < 1.0, (v, c)
        assert abs(c["correction_ms"] - truth) < 1.0, (v, c)
    live = (tmp_path / "run" / "v0.launcher.log").read_text()
    for v in (1, 2, 3, 4):
        side = "ahead of" if MIXED_OFFSETS_MS[v] > 0 else "behind"
        assert f"warning: vessel {v}'s clock is " in live and side in live, live
    warnings = o.metrics["clocks"]["warnings"]
    assert len(warnings) == 4 and all("corrected to" in w for w in warnings), warnings
    _few_rejected(o)
    # bounded: never much further than the paper's fleet starts (11.03 m; 11.16 m seen on a
    # machine at load 7), and converged, against the slots as the command moved them
    assert o.metrics["max_error_m"] < 11.5 and o.converged, o.row()

    r, = answered
    assert r.returncode == 0 and r.stdout.startswith("accepted: formation"), (r.stdout, r.stderr)
    run = tmp_path / "run"
    record, = parse_records((run / "v0" / "commands.jsonl").read_text())
    assert isinstance(record.command, Formation) and f"step {record.step} " in r.stdout
    assert COMMAND_AT_S < record.at_s < COMMAND_AT_S + 4.0, record
    base = load_scenario(str(tmp_path / "paper-variant.toml"))
    rows = read_trajectory(run / "v0" / "trajectory.csv", base.dt)
    new = edge_series(base.formation, rows, commanded(base, (record,)).schedule)
    old = edge_series(base.formation, rows)
    last = new[0].t > CLOCKS_RUN_S - 3.0
    figures = {s.name: (float(s.position[last].max()), float(b.position[last].max()))
               for s, b in zip(new, old, strict=True)}
    print("last 3 s: against the commanded slots, against the old:", figures)
    # 0.1-1.5 mm on a quiet machine, 10-12 mm under the suite's load: either way in the new
    # formation, not the old
    for name, (now, before) in figures.items():
        assert now < 0.02 and before > 0.5, (name, figures)


def _few_rejected(o: Outcome) -> None:
    """Next to no message rejected as from the future or off the schedule's clock: a receiver a
    busy machine woke a few steps late may reject one or two; uncorrected (1 s apart, 0.5 s
    beyond the correction) nearly every message of a skewed link is."""
    assert o.row()["future_or_clock"] <= 0.005 * o.metrics["steps"], o.metrics["neighbours"]


# -- router mode, under attack from inside the lab (tests/lab_attacks.py) ---------------------

ROUTER_S = 20.0  # settled by 11 s; the final error is the maximum of the last 5 s
# Realtime on a shared machine is not deterministic: quiet router runs' final errors spread over
# 1.5-9 mm (five runs, load 2-4 from other work). A forgery that got through would move a
# vessel metres (issue 10: 20 m; a position of 1e30 m); a run within 2 cm of its quiet twin,
# converged, is the same result.
SAME_RESULT_M = 0.02


@pytest.fixture(scope="module")
def router_quiet(tmp_path_factory: pytest.TempPathFactory) -> RouterRun:
    """The paper's fleet in router mode across the lab's hosts, realtime, secure: every vessel
    a client of the router on the coordinator's host, over QUIC with mutual TLS. Once for
    the module: the attacked run's quiet twin."""
    with lab_or_skip([host_name(v) for v in VESSELS]) as lab:
        run = run_router(lab, tmp_path_factory.mktemp("router-quiet"), ROUTER_S, attacked=False)
    print(f"router mode, quiet: {run.row('quiet')}")
    return run


def test_router_mode_across_hosts_in_realtime_converges(router_quiet: RouterRun) -> None:
    m = router_quiet.metrics
    assert m["converged"] and m["final_error_m"] < 0.05, router_quiet.row("")
    for v, s in router_quiet.stats.items():
        assert s["bad_messages"] == 0 and s["rejected"] == 0, (v, s["links"])


def test_in_router_mode_attacks_from_inside_the_lab_change_nothing(
    lab: Lab, tmp_path: Path, router_quiet: RouterRun
) -> None:
    """Every attack of tests/lab_attacks.py at once, from vessel 3's host, which holds vessel
    3's stolen files: sessions without valid credentials; vessel 3's credentials putting on the
    leader's and vessel 1's keys and the start key; implausible messages and a flood on vessel
    3's own key. Each lands where the design says: no session opens; the router tells the thief
    of no subscriber but on vessel 3's key (its access control), so nothing reaches vessels
    0-3; vessel 4 counts every forgery by its reason and the flood's excess as `rate`. Nothing
    else changes: every vessel sends every step, and the fleet converges as its quiet twin."""
    run = run_router(lab, tmp_path, ROUTER_S, attacked=True)
    quiet = router_quiet.metrics
    print(f"router mode, attacked: {run.row('attacked')}")
    assert run.attack is not None
    a, sent = run.attack, run.attack["sent"]
    # the attacks did run: from before the start to the end
    assert sent["start"] > 500 and sent["spoofed leader"] > 500, sent
    assert sent["flood"] > 2000 and all(sent.get(k, 0) >= 5 for k in FORGERIES), sent
    # a forged leader without valid credentials: no session opens
    assert set(a["refused"]) == {"no certificate", "another CA's leader", "plain udp"}, a
    assert "OPENED" not in a["refused"].values(), a["refused"]
    # vessel 3's credentials are good for vessel 3's keys only
    assert a["matching"] == {"leader": False, "vessel 1": False, "start": False,
                             "vessel 3": True}, a["matching"]
    for v in (0, 1, 2, STOLEN):
        s = run.stats[v]
        assert s["bad_messages"] == 0 and s["rejected"] == 0, (v, s["links"])
    assert run.rejected("4<-2") == {}
    # on vessel 3's own key, at vessel 4: each forgery by its reason, the flood's excess unread
    # (exactly, in every run so far; a vessel 4 woken several steps late could let its rate
    # limit drop one or two, as `rate`)
    got = run.rejected("4<-3")
    for kind in ("position", "velocity", "clock", "wrong_vessel"):
        assert sent[kind] - 2 <= got.get(kind, 0) <= sent[kind], (kind, got, sent)
    future = sent["future"] + sent["ahead"]
    assert future - 2 <= got.get("future", 0) <= future, (got, sent)
    assert got.get("malformed", 0) >= sent["malformed"], (got, sent)  # and the flood's decoded
    assert got.get("rate", 0) > 0.5 * sent["flood"], (got, sent)
    # nothing else changed: a rejected message cuts no vessel's send rate (vessel 4's reports
    # on vessel 3's link are made of what it accepted), and the fleet converges as its quiet
    # twin did
    forging = 7.0  # tests/lab_attacks.run_router's forgeries from 7 s on
    for v, s in run.stats.items():
        assert rate_cuts(s, forging) <= rate_cuts(router_quiet.stats[v], forging) + 1, (
            v, s.get("sent"), router_quiet.stats[v].get("sent"))
    m = run.metrics
    assert m["converged"], run.row("attacked")
    assert abs(m["settle_time_s"] - quiet["settle_time_s"]) < 2.0, (m["settle_time_s"], quiet)
    assert m["final_error_m"] < quiet["final_error_m"] + SAME_RESULT_M, (
        m["final_error_m"], quiet["final_error_m"], m["edges"])
    for edge in ("1<-0", "2<-1", "4<-3"):
        assert m["edges"][edge]["final_error_m"] < 0.05, m["edges"]
