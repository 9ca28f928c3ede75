"""The network lab itself (tests/netlab.py): reachability, each fault measured, cleanup.

Run with -s to see the measured figures. Needs root (network namespaces); skips, and says why,
only where a lab truly cannot be made.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.netlab import Lab, lab_or_skip, namespaces_with_prefix, unavailable_reason

PROBE = str(Path(__file__).with_name("netlab_probe.py"))
ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
UDP, TCP, SINK = 7000, 7001, 7002

pytestmark = [pytest.mark.slow, pytest.mark.serial]
# what netlab_probe.py prints: {"sent": int, "received": int, "rtt_ms": [float, ...]}
Probe = dict[str, Any]


@pytest.fixture(scope="module")
def shared_lab() -> Iterator[Lab]:
    with lab_or_skip(3) as lab:
        for name in lab.hosts:
            lab.popen(name, [PY, PROBE, "udp-echo", str(UDP)])
            lab.popen(name, [PY, PROBE, "tcp-echo", str(TCP)])
        wait_for(lambda: probe(lab, "h0", "h1", count=1)["received"] == 1, "echo servers")
        yield lab


@pytest.fixture
def lab(shared_lab: Lab) -> Iterator[Lab]:
    """The module's lab, with every fault a test left undone afterwards."""
    yield shared_lab
    for fault in list(shared_lab.faults()):
        fault.undo()


def wait_for(cond: object, what: str, timeout: float = 5.0) -> float:
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if callable(cond) and cond():
            return time.monotonic() - start
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {timeout} s")


def probe(lab: Lab, src: str, dst: str, count: int = 20, interval: float = 0.005,
          proto: str = "udp") -> Probe:
    port = UDP if proto == "udp" else TCP
    r = lab.run(src, [PY, PROBE, f"{proto}-probe", lab.hosts[dst].address, str(port), str(count),
                      str(interval)])
    result: Probe = json.loads(r.stdout)
    return result


def delivered(result: Probe) -> float:
    return float(result["received"] / result["sent"])


def median_rtt(result: Probe) -> float:
    assert result["rtt_ms"], result
    return float(statistics.median(result["rtt_ms"]))


def alive(pid: int) -> bool:
    """Running (a zombie is not: it has ended and only waits for its parent to read it)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


def test_unavailable_reason_is_none_as_root() -> None:
    # CI runs as root with the tools installed: there the lab must run, not skip
    if os.geteuid() == 0 and os.environ.get("CI"):
        assert unavailable_reason() is None


def test_hosts_reach_each_other_over_tcp(lab: Lab) -> None:
    assert len({h.address for h in lab.hosts.values()}) == 3
    for src in lab.hosts:
        for dst in lab.hosts:
            if src != dst:
                assert delivered(probe(lab, src, dst, count=3, proto="tcp")) == 1.0


def test_loss_30_percent_in_from_one_peer(lab: Lab) -> None:
    lab.loss("h1", 30, direction="in", peer="h0")
    lossy = probe(lab, "h0", "h1", count=1000, interval=0.001)
    other = probe(lab, "h2", "h1", count=200, interval=0.002)
    lost = 1 - delivered(lossy)
    print(f"\nloss 30% in at h1 from h0: {lost:.1%} of 1000 UDP datagrams lost; "
          f"h2->h1 {1 - delivered(other):.1%} lost")
    # binomial sd at n=1000 is 1.45 points: ±6 is 4 sd, and still catches a wrong rate
    assert lost == pytest.approx(0.30, abs=0.06)
    assert delivered(other) == 1.0


def test_loss_out_both_ways(lab: Lab) -> None:
    lab.loss("h1", 30, direction="both")
    lost = 1 - delivered(probe(lab, "h0", "h1", count=1000, interval=0.001))
    print(f"\nloss 30% both ways at h1: {lost:.1%} of UDP round trips lost (expected 51%)")
    assert lost == pytest.approx(1 - 0.7 * 0.7, abs=0.07)  # sd 1.6 points


@pytest.mark.parametrize("proto", ["udp", "tcp"])
def test_delay_50ms_in(lab: Lab, proto: str) -> None:
    base = probe(lab, "h0", "h1", count=100, interval=0.01, proto=proto)
    lab.delay("h1", 50, direction="in", peer="h0")
    delayed = probe(lab, "h0", "h1", count=100, interval=0.01, proto=proto)
    other = probe(lab, "h2", "h1", count=20, interval=0.01, proto=proto)
    rtts = sorted(delayed["rtt_ms"])
    added = [r - median_rtt(base) for r in rtts]
    p95 = added[int(0.95 * len(added)) - 1]
    print(f"\ndelay 50 ms in at h1 ({proto}): round trip {median_rtt(base):.2f} -> "
          f"{median_rtt(delayed):.2f} ms median; added min {added[0]:.2f} median "
          f"{statistics.median(added):.2f} p95 {p95:.2f} max {added[-1]:.2f} ms; "
          f"h2->h1 {median_rtt(other):.2f} ms")
    assert delivered(delayed) == 1.0
    assert added[0] >= 49.5 and statistics.median(added) <= 53.0
    assert p95 <= 70.0  # the probes themselves run at normal priority on a busy machine
    assert median_rtt(other) < 10.0  # only the packets from h0


@pytest.mark.parametrize(("direction", "added_ms"), [("out", 50.0), ("both", 100.0)])
def test_delay_out_and_both_ways(lab: Lab, direction: str, added_ms: float) -> None:
    base = median_rtt(probe(lab, "h0", "h1", count=50, interval=0.01))
    lab.delay("h1", 50, direction=direction)  # type: ignore[arg-type]
    delayed = median_rtt(probe(lab, "h0", "h1", count=50, interval=0.01))
    print(f"\ndelay 50 ms {direction} at h1: round trip +{delayed - base:.2f} ms")
    assert delayed - base == pytest.approx(added_ms + 0.3, abs=2.5)


def test_link_down_cuts_and_link_up_restores(lab: Lab) -> None:
    lab.link_down("h1")
    assert delivered(probe(lab, "h0", "h1", count=20)) == 0.0
    assert delivered(probe(lab, "h1", "h2", count=20)) == 0.0
    assert delivered(probe(lab, "h0", "h2", count=20)) == 1.0
    lab.link_up("h1")
    back = wait_for(lambda: delivered(probe(lab, "h0", "h1", count=5)) == 1.0, "link up")
    print(f"\nlink_down cuts h1 off; after link_up traffic flows again within {back:.2f} s")


def test_rate_limit_caps_throughput(lab: Lab) -> None:
    kbit = 2000
    sink = lab.popen("h1", [PY, PROBE, "tcp-sink", str(SINK)], stdout=subprocess.PIPE, text=True)
    wait_for(lambda: lab.run("h0", [PY, "-c", f"import socket; socket.create_connection("
                                     f"('{lab.hosts['h1'].address}', {SINK}))"],
                             check=False).returncode == 0, "sink")
    assert sink.stdout is not None
    sink.stdout.readline()  # the probing connection
    lab.rate_limit("h0", kbit, burst_bytes=8192)
    lab.run("h0", [PY, PROBE, "tcp-send", lab.hosts["h1"].address, str(SINK), "3"])
    got = json.loads(sink.stdout.readline())
    rate = got["bytes"] * 8 / 1000 / got["seconds"]
    print(f"\nrate_limit {kbit} kbit/s out of h0: TCP goodput {rate:.0f} kbit/s "
          f"({rate / kbit:.0%} of the rate, {got['bytes']} bytes in {got['seconds']:.2f} s)")
    # goodput is below the wire rate by the headers (~5 % at 1448-byte segments)
    assert 0.80 * kbit <= rate <= 1.02 * kbit


def test_partition_and_heal(lab: Lab) -> None:
    cut = lab.partition(["h0", "h1"], ["h2"])
    for a, b in (("h0", "h2"), ("h2", "h0"), ("h1", "h2"), ("h2", "h1")):
        assert delivered(probe(lab, a, b, count=10)) == 0.0, (a, b)
    assert delivered(probe(lab, "h0", "h1", count=10)) == 1.0
    assert delivered(probe(lab, "h1", "h0", count=10, proto="tcp")) == 1.0
    cut.heal()
    assert delivered(probe(lab, "h0", "h2", count=10)) == 1.0
    assert delivered(probe(lab, "h2", "h1", count=10, proto="tcp")) == 1.0


# --- cleanup ---------------------------------------------------------------------------------

STUBBORN = textwrap.dedent("""
    import os, signal, subprocess, sys, time
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    print(child.pid, flush=True)
    time.sleep(600)
""")


def test_close_ends_process_groups_and_deletes_namespaces() -> None:
    with lab_or_skip(["a", "b"]) as lab:
        sleeper = lab.popen("a", ["sleep", "600"])
        stubborn = lab.popen("b", [PY, "-c", STUBBORN], stdout=subprocess.PIPE, text=True)
        assert stubborn.stdout is not None
        grandchild = int(stubborn.stdout.readline())
        lab.delay("a", 10)
        pids = [*lab.pids(), grandchild]
        assert len(lab.namespaces()) == 3
        assert all(alive(p) for p in pids)
    assert sleeper.returncode == -signal.SIGTERM
    assert stubborn.returncode == -signal.SIGKILL  # ignored SIGTERM: killed after the grace
    wait_for(lambda: not alive(grandchild), "grandchild gone")
    assert [p for p in pids if alive(p)] == []
    assert namespaces_with_prefix(lab.prefix) == []
    lab.close()  # idempotent


def test_exception_inside_with_still_cleans_up() -> None:
    with pytest.raises(RuntimeError, match="boom"), lab_or_skip(2) as lab:
        p = lab.popen("h0", ["sleep", "600"])
        raise RuntimeError("boom")
    assert not alive(p.pid)
    assert namespaces_with_prefix(lab.prefix) == []


CHILD = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, sys.argv[1])
    from tests.netlab import Lab
    lab = Lab(2)
    lab.popen("h0", ["sleep", "600"])
    lab.delay("h1", 20)
    print(json.dumps({"prefix": lab.prefix, "pids": lab.pids()}), flush=True)
    time.sleep(600)
""")


def test_sigterm_to_lab_owner_cleans_up() -> None:
    if (reason := unavailable_reason()) is not None:
        pytest.skip(f"netlab: {reason}")
    owner = subprocess.Popen([PY, "-c", CHILD, str(ROOT)], stdout=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        assert owner.stdout is not None
        info = json.loads(owner.stdout.readline())
        assert len(namespaces_with_prefix(info["prefix"])) == 3
        assert all(alive(p) for p in info["pids"])
        owner.send_signal(signal.SIGTERM)
        assert owner.wait(20) == -signal.SIGTERM  # the previous (default) handler still ran
    finally:
        if owner.poll() is None:
            owner.kill()
    assert namespaces_with_prefix(info["prefix"]) == []
    assert [p for p in info["pids"] if alive(p)] == []


def test_start_removes_only_leftovers_of_dead_labs() -> None:
    if (reason := unavailable_reason()) is not None:
        pytest.skip(f"netlab: {reason}")
    from pyroute2 import netns

    dead = subprocess.Popen(["true"])
    dead.wait()
    names = [f"flt{dead.pid}xdead01-h0", f"flt{os.getpid()}xlive01-h0", "fltnotalab-h0"]
    for n in names:
        netns.create(n)
    try:
        with Lab(1) as lab:
            assert lab.removed_leftovers == [names[0]]
        assert set(names[1:]) <= set(netns.listnetns())
    finally:
        for n in names:
            if n in netns.listnetns():
                netns.remove(n)


def test_a_host_s_clock_is_skewed_for_python_and_zenoh_alike(lab: Lab) -> None:
    """skew_clock: a process on the host sees its wall clock off by the offset, in its main
    thread and another, and in a Zenoh timestamp (made by Zenoh's Rust code), drifting as told;
    its monotonic clock and its sleeps stay the machine's. The other hosts are untouched, and
    processes started after undo() are on the machine's clock again."""
    from tests.netlab import clock_unavailable_reason

    reason = clock_unavailable_reason()
    if reason is not None:
        pytest.skip(f"netlab: {reason}")
    fault = lab.skew_clock("h1", -0.5, drift_ppm=1000.0)
    assert fault.description == "clock -500 ms, drift +1000 ppm at h1"
    seen = json.loads(lab.run("h1", [PY, PROBE, "clock", "3"]).stdout)
    plain = json.loads(lab.run("h2", [PY, PROBE, "clock", "0"]).stdout)
    print(f"h1 {seen}\nh2 {plain}")
    for when, elapsed in (("at_start", 0.3), ("later", 3.5)):
        c = seen[when]
        # within the process's start-up and 1000 ppm of its elapsed time
        want = -500.0 + elapsed
        for key in ("wall_ms", "thread_wall_ms", "zenoh_ms"):
            assert abs(c[key] - want) < 1.5, (when, key, c)
        assert abs(c["monotonic_ms"]) < 0.5 and 49.0 < c["sleep_50_ms"] < 60.0, c
    assert 2.5 < seen["later"]["wall_ms"] - seen["at_start"]["wall_ms"] < 4.5  # the drift
    assert abs(plain["later"]["wall_ms"]) < 0.5 and abs(plain["later"]["zenoh_ms"]) < 0.5
    fault.undo()
    after = json.loads(lab.run("h1", [PY, PROBE, "clock", "0"]).stdout)
    assert abs(after["later"]["wall_ms"]) < 0.5
    with pytest.raises(ValueError, match="offset_s"):
        lab.skew_clock("h1", float("nan"))
    with pytest.raises(ValueError, match="drift_ppm"):
        lab.skew_clock("h1", 0.0, drift_ppm=1e9)
