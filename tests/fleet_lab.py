"""A fleet across the hosts of a network lab (tests/netlab.py): one vessel per host namespace,
one `flotilla run --hosts FILE --host NAME` per host, as a user runs it on real machines.

Used by tests/test_hosts.py (assertions) and benchmarks/bench_netfaults.py (the figures of the
fault table in docs/real-links.md): one way to start, watch and merge such a fleet.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flotilla.common.network.placement import DEFAULT_LINK
from flotilla.launch.inputs.toml_text import to_toml
from tests.cli_helpers import ROOT, flotilla, variant
from tests.conftest import scenario_data
from tests.netlab import Direction, Fault, Lab, interface_index

PORT = 7447  # every host is its own network stack: the same port on each is no collision


def host_name(vessel: int) -> str:
    return f"v{vessel}"


@dataclass
class LabFleet:
    """The scenario's fleet, vessel v on lab host ``v<v>``; the leader's host coordinates."""

    lab: Lab
    scenario: Path
    vessels: list[int]
    work: Path
    clock: str = "realtime"
    secure: bool = True
    lease_ms: int | None = None
    zenoh: str = "peer"
    link: str | None = None  # the fleet file's link (None: its default)
    observer: bool = True  # the fleet file's observer (on the coordinator)
    launchers: dict[str, subprocess.Popen[str]] = field(default_factory=dict)
    started_wall: float | None = None

    def __post_init__(self) -> None:
        self.work.mkdir(parents=True, exist_ok=True)
        doc: dict[str, Any] = {
            "port": PORT,
            "hosts": {
                host_name(v): {"address": self.lab.hosts[host_name(v)].address, "vessels": [v]}
                for v in self.vessels
            },
        }
        if self.lease_ms is not None:
            doc["lease_ms"] = self.lease_ms
        if self.zenoh != "peer":
            doc["zenoh"] = self.zenoh
        if self.link is not None:
            doc["link"] = self.link
        if not self.observer:
            doc["observer"] = False
        self.fleet_file = self.work / "fleet.toml"
        self.fleet_file.write_text(to_toml(doc))
        self.keys = self.work / "keys"
        if self.secure:
            r = flotilla("keys", str(self.scenario), "--hosts", str(self.fleet_file),
                         "--out", str(self.keys))
            if r.returncode != 0:
                raise RuntimeError(f"flotilla keys failed: {r.stderr}")

    def out(self, vessel: int) -> Path:
        return self.work / host_name(vessel)

    def start(self, *flags: str) -> None:
        """One launcher per host, the coordinator (the leader's) last: the others wait for it."""
        for v in sorted(self.vessels, reverse=True):
            name = host_name(v)
            cred = ["--keys", str(self.keys / name)] if self.secure else ["--insecure"]
            argv = [
                sys.executable, "-m", "flotilla.launch", "run", str(self.scenario), "--hosts",
                str(self.fleet_file), "--host", name, *cred, "--clock", self.clock, "--out",
                str(self.out(v)), "--viewer", "none", "--quiet", *flags,
            ]
            err = (self.work / f"{name}.launcher.log").open("w")
            self.launchers[name] = self.lab.popen(
                name, argv, stdout=err, stderr=subprocess.STDOUT, text=True, cwd=ROOT
            )

    def wait_started(self, timeout: float = 60.0) -> float:
        """The wall time the leader began to step (its log appears within 0.1 s of it)."""
        log = self.out(0) / "vessels" / "0.msgs"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if log.exists() and log.stat().st_size > 0:
                self.started_wall = time.time()
                return self.started_wall
            dead = {n: p.returncode for n, p in self.launchers.items() if p.poll() is not None}
            if dead:
                raise RuntimeError(f"launchers ended before the start: {dead}\n{self.logs()}")
            time.sleep(0.02)
        raise RuntimeError(f"the fleet did not start within {timeout:.0f} s\n{self.logs()}")

    def sim_time(self, wall: float) -> float:
        """A wall time as the run's simulated time (the leader's first step is t = 0)."""
        stats = json.loads((self.out(0) / "vessels" / "0.json").read_text())
        return wall - float(stats["first_step_wall"])

    def wait(self, timeout: float) -> dict[str, int]:
        deadline = time.monotonic() + timeout
        codes = {}
        for name, p in self.launchers.items():
            try:
                codes[name] = p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                codes[name] = -999
        return codes

    def logs(self) -> str:
        out = []
        for f in sorted(self.work.glob("*.launcher.log")):
            out.append(f"--- {f.name}\n{f.read_text()[-1500:]}")
        for f in sorted(self.work.glob("v*/vessels/*.stderr")):
            text = f.read_text().strip()
            if text:
                out.append(f"--- {f.parent.parent.name}/{f.name}\n{text[-800:]}")
        return "\n".join(out)

    def merge(self) -> dict[str, Any]:
        """Every host's vessel logs gathered into the coordinator's directory, then
        `flotilla merge` (the last step of docs/several-machines.md; with the leader's
        commands.jsonl where an operator commanded the run); its metrics.json."""
        into = self.out(0)
        for v in self.vessels:
            if v == 0:
                continue
            for f in (self.out(v) / "vessels").glob(f"{v}.*"):
                shutil.copy2(f, into / "vessels" / f.name)
        # an operator's commands: the results are measured against the mission they made
        commands = into / "commands.jsonl"
        replayed = ("--commands", str(commands)) if commands.is_file() and commands.stat(
        ).st_size else ()
        r = flotilla("merge", str(self.scenario), str(into), "--force", *replayed, timeout=180)
        if r.returncode not in (0, 1):
            raise RuntimeError(f"merge failed ({r.returncode}): {r.stderr}\n{self.logs()}")
        metrics: dict[str, Any] = json.loads((into / "metrics.json").read_text())
        return metrics


def events(metrics: dict[str, Any], follower: int, neighbour: int) -> list[tuple[float, str]]:
    """The follower's view of one in-neighbour: (simulated time, status) at every change."""
    return [
        (float(e["t"]), str(e["status"]))
        for e in metrics["neighbours"][str(follower)]["events"]
        if e["neighbour"] == neighbour
    ]


def fresh_again_after(metrics: dict[str, Any], follower: int, neighbour: int, t: float) -> float:
    """How long after simulated time ``t`` the follower had fresh data from the neighbour
    again (inf if never)."""
    later = [te for te, s in events(metrics, follower, neighbour) if te >= t and s == "fresh"]
    return min(later) - t if later else float("inf")



RTO_MIN_LOCK = 1 << 13  # RTAX_LOCK bit of RTAX_RTO_MIN: TCP reads rto_min only when locked


def tune_tcp_for_loss(lab: Lab) -> None:
    """What docs/real-links.md advises for a lossy radio link, on every host: on the fleet's route,
    TCP's minimum retransmission timeout at 5 ms instead of the kernel's 200 ms and ACKs at once
    instead of delayed, which would inflate the RTT TCP measures (`ip route replace SUBNET dev
    eth0 ... rto_min lock 5ms quickack 1`, here through netlink); and linear, not exponential,
    retransmission timeouts for thin streams (`sysctl net.ipv4.tcp_thin_linear_timeouts=1`),
    which a vessel's state stream is: one small segment in flight."""
    from pyroute2 import IPRoute

    for h in lab.hosts.values():
        lab.run(h.name, ["sysctl", "-qw", "net.ipv4.tcp_thin_linear_timeouts=1"])
        with IPRoute(netns=h.netns) as ipr:
            index = interface_index(ipr, h.ifname)
            ipr.route(
                "replace", dst=str(lab.subnet), oif=index, prefsrc=h.address, scope="link",
                proto="kernel", metrics={"lock": RTO_MIN_LOCK, "rto_min": 5, "quickack": 1},
            )


def tune_tcp_for_cuts(lab: Lab) -> None:
    """What docs/real-links.md advises where links can be cut for longer than Zenoh's lease, on
    every host: TCP gives a dead connection up after 5 retransmissions (`sysctl
    net.ipv4.tcp_retries2=5`, about 6 s from the kernel's 200 ms minimum RTO; the default 15
    takes some 15 minutes). A Zenoh peer whose send task is stuck on such a socket cannot end
    the expired session, and merges the peer's reconnection into it (eclipse-zenoh/zenoh#1886,
    #2806): nothing flows until TCP gives up or retransmits again."""
    for h in lab.hosts.values():
        lab.run(h.name, ["sysctl", "-qw", "net.ipv4.tcp_retries2=5"])


Link = tuple[int, int]  # (follower, neighbour)
Play = Callable[["LabFleet", float, dict[str, float]], None]


@dataclass(frozen=True)
class Case:
    """One fault on the lab's links, as a row of docs/real-links.md's table.

    ``before`` sets a fault up before the fleet starts (loss, delay, a rate limit: the whole
    run); ``during`` plays one on the run's clock (from t0, the wall time of the start) and puts
    the wall time the network came back in ``log["up"]``. ``watch`` are the links whose message
    age and recovery the row reports.
    """

    name: str
    duration: float = 20.0  # settled by 11 s; the final error is the maximum of the last 5 s
    network: dict[str, Any] = field(default_factory=dict)  # the scenario's [network] changes
    controller: dict[str, Any] = field(default_factory=dict)  # ... and [controller] changes
    lease_ms: int | None = None
    link: str | None = None  # the fleet file's link kind (None: its default)
    before: Callable[[Lab], None] | None = None
    during: Play | None = None
    watch: tuple[Link, ...] = ((1, 0),)
    observer: bool = True  # the fleet file's: an observer on the coordinator


@dataclass
class Outcome:
    case: Case
    metrics: dict[str, Any]
    recovered_s: float | None  # after log["up"]: until every watched link is fresh again

    @property
    def converged(self) -> bool:
        return bool(self.metrics["converged"])

    def age(self, link: Link | None = None) -> dict[str, float]:
        f, n = link or self.case.watch[0]
        return dict(self.metrics["links"][f"{f}<-{n}"])

    def row(self) -> dict[str, Any]:
        m, age = self.metrics, self.age()
        return {
            "case": self.case.name,
            "transport": self.case.link or DEFAULT_LINK,
            "settle_s": m["settle_time_s"],
            "final_mm": round(m["final_error_m"] * 1000, 1),
            "converged": m["converged"],
            "link": "{}<-{}".format(*self.case.watch[0]),
            "age_p50_ms": age["p50_ms"],
            "age_p99_ms": age["p99_ms"],
            "age_max_ms": age["max_ms"],
            "recovered_s": None if self.recovered_s is None else round(self.recovered_s, 2),
            **clock_row(m),
        }


def run_case(lab: Lab, work: Path, case: Case) -> Outcome:
    """The paper's fleet across the lab's hosts (realtime, secure) under ``case``."""
    network: dict[str, Any] = {"compensate": False, **case.network}
    work.mkdir(parents=True, exist_ok=True)
    controller = scenario_data("paper")["controller"] | case.controller
    scenario = variant(work, "paper", duration=case.duration, network=network,
                       controller=controller)
    fleet = LabFleet(lab, scenario, [0, 1, 2, 3, 4], work / "run", lease_ms=case.lease_ms,
                     link=case.link, observer=case.observer)
    faults: list[Fault] = []
    if case.before is not None:
        before = {id(f) for f in lab.faults()}
        case.before(lab)
        faults = [f for f in lab.faults() if id(f) not in before]
    log: dict[str, float] = {}
    try:
        fleet.start()
        t0 = fleet.wait_started()
        if case.during is not None:
            case.during(fleet, t0, log)
        codes = fleet.wait(timeout=case.duration + 90)
        if any(c != 0 for c in codes.values()):
            raise RuntimeError(f"{case.name}: launchers ended with {codes}\n{fleet.logs()}")
        metrics = fleet.merge()
    finally:
        for f in faults:
            f.undo()
        for p in fleet.launchers.values():
            if p.poll() is None:
                p.kill()
    recovered = None
    if "up" in log:
        up = fleet.sim_time(log["up"])
        recovered = max(fresh_again_after(metrics, f, n, up) for f, n in case.watch)
    return Outcome(case, metrics, recovered)


def at(t0: float, t: float) -> None:
    """Sleep until ``t`` seconds after the run's start."""
    time.sleep(max(0.0, t0 + t - time.time()))


def cut(host: str, at_s: float, seconds: float) -> Play:
    def play(fleet: LabFleet, t0: float, log: dict[str, float]) -> None:
        at(t0, at_s)
        fleet.lab.link_down(host)
        at(t0, at_s + seconds)
        fleet.lab.link_up(host)
        log["up"] = time.time()

    return play


def partition(a: list[str], b: list[str], at_s: float, seconds: float) -> Play:
    def play(fleet: LabFleet, t0: float, log: dict[str, float]) -> None:
        at(t0, at_s)
        split = fleet.lab.partition(a, b)
        at(t0, at_s + seconds)
        split.undo()
        log["up"] = time.time()

    return play


LOSS_FROM_S = 1.0  # loss starts once the fleet runs: the rows measure a link that turns bad,
# not TCP handshakes under loss (a SYN lost costs a whole second, and a follower that starts
# without its neighbour holds)


def _lossy(percent: float, direction: Direction) -> Play:
    def play(fleet: LabFleet, t0: float, log: dict[str, float]) -> None:
        at(t0, LOSS_FROM_S)
        fleet.lab.loss(host_name(1), percent, direction=direction)

    return play


def _loss_cases() -> list[Case]:
    out = []
    for percent, direction in ((10, "in"), (30, "in"), (10, "both"), (30, "both")):
        where = "into host 1" if direction == "in" else "both ways at host 1"
        # 30 %: a fleet that settles late (15 s or so) is given time to show it
        duration = 30.0 if percent == 30 else 20.0
        name = f"loss {percent} % {where}"
        out.append(Case(name, duration, during=_lossy(percent, direction)))
        for tuned in (False, True):
            out.append(Case(f"{name}, TCP" + (" tuned" if tuned else ""), duration, link="tcp",
                            before=tune_tcp_for_loss if tuned else None,
                            during=_lossy(percent, direction)))
    # what docs/real-links.md advises for a lossy link: TCP tuned, and the law told to expect old
    # messages (predict them forward; a neighbour is lost only after 1 s of silence)
    out.append(Case("loss 30 % into host 1, TCP tuned, compensation on, lost after 1 s", 30.0,
                    network={"compensate": True, "lost_after_s": 1.0}, link="tcp",
                    before=tune_tcp_for_loss, during=_lossy(30, "in")))
    return out


def _delay(ms: float) -> Callable[[Lab], None]:
    def before(lab: Lab) -> None:
        lab.delay(host_name(1), ms, direction="in", peer=host_name(0))

    return before


def _thin(kbit: float) -> Callable[[Lab], None]:
    def before(lab: Lab) -> None:
        lab.rate_limit(host_name(0), kbit=kbit)

    return before


def _delay_cases() -> list[Case]:
    out = []
    for ms in (50.0, 100.0):
        for comp in (True, False):
            on = "on" if comp else "off"
            net = {"compensate": comp}
            link = {"link": [{"follower": 1, "neighbour": 0, "delay_ms": ms}]}
            out.append(Case(f"delay {ms:.0f} ms 0->1, real, compensation {on}", network=net,
                            before=_delay(ms)))
            out.append(Case(f"delay {ms:.0f} ms 0->1, in-process, compensation {on}",
                            network=net | link))
    return out


SIDE_A, SIDE_B = [host_name(0), host_name(1)], [host_name(2), host_name(3), host_name(4)]


def _cut_cases() -> list[Case]:
    """Cuts and a partition, on each kind of link: the session lease, TCP's retransmission
    timeouts and QUIC's probe timeouts decide how soon the data flows again. The rows tuned
    for TCP are for TCP only."""
    watch = ((1, 0), (2, 1))
    out = []
    for link in ("quic", "tcp"):
        suffix = "" if link == DEFAULT_LINK else f", {link.upper()}"
        out += [
            Case(f"cut host 1 for 3 s{suffix}", 20.0, link=link,
                 during=cut(host_name(1), 6.0, 3.0), watch=watch),
            Case(f"cut host 1 for 15 s (lease 10 s){suffix}", 45.0, link=link,
                 during=cut(host_name(1), 6.0, 15.0), watch=watch),
            Case(f"cut host 1 for 5 s, lease 2 s{suffix}", 40.0, lease_ms=2000, link=link,
                 during=cut(host_name(1), 6.0, 5.0), watch=watch),
            # 30 s: 2, 3 and 4 hold without thrust through the partition and fall some 2.6 m
            # behind, so the fleet settles again only at 16.9 s on a quiet machine; a 20 s run
            # left too little time, and on a busy one it ended before the fleet had settled
            Case(f"partition {{0,1}} | {{2,3,4}} for 3 s{suffix}", 30.0, link=link,
                 during=partition(SIDE_A, SIDE_B, 6.0, 3.0), watch=((3, 0), (2, 1))),
        ]
    out += [
        Case("cut host 1 for 15 s (lease 10 s), TCP, tcp_retries2 5", 45.0, link="tcp",
             before=tune_tcp_for_cuts, during=cut(host_name(1), 6.0, 15.0), watch=watch),
        Case("cut host 1 for 15 s (lease 10 s), TCP, tcp_retries2 5, headings wrapped", 45.0,
             link="tcp", controller={"wrap_heading": True}, before=tune_tcp_for_cuts,
             during=cut(host_name(1), 6.0, 15.0), watch=watch),
        Case("cut host 1 for 15 s (lease 10 s), headings wrapped", 45.0,
             controller={"wrap_heading": True}, during=cut(host_name(1), 6.0, 15.0),
             watch=watch),
    ]
    return out


def _thin_everywhere(kbit: float) -> Callable[[Lab], None]:
    def before(lab: Lab) -> None:
        for name in lab.hosts:
            lab.rate_limit(name, kbit=kbit)

    return before


def thin_case(kbit: float, percent: float = 0.0) -> Case:
    """A radio's air rate out of every host (tbf), with loss both ways at host 1 (as the loss
    rows): the send rate must fit the link (common.link.send_rate). No observer (the fleet
    file's observer = false): its telemetry, every step's full message of every vessel, is
    more than such a link carries; the vessels' logs are merged after the run."""
    lossy = f", loss {percent:g} % both ways at host 1" if percent else ""
    return Case(f"every host at {kbit:g} kbit/s{lossy}", 30.0, before=_thin_everywhere(kbit),
                during=_lossy(percent, "both") if percent else None, watch=((1, 0), (2, 1)),
                observer=False)


# the thin links; bench_netfaults.py --heat-map runs the whole grid of rates and losses
THIN_LINKS = ((64.0, 0.0), (64.0, 10.0), (160.0, 30.0))

# Hosts' clocks (tests/netlab.Lab.skew_clock), as offsets from the machine's and the
# coordinator's (host v0's, the leader's): hosts 1 and 4 ahead, 2 and 3 behind, so that every
# link of the paper's graph joins two clocks that disagree (1<-0, 3<-0 by the offset; 2<-1,
# 4<-2, 4<-3 by twice it).
CLOCK_SIGNS = {0: 0.0, 1: 1.0, 2: -1.0, 3: -1.0, 4: 1.0}


def _clocks(offsets_s: dict[int, float], drift_ppm: dict[int, float]) -> Callable[[Lab], None]:
    def before(lab: Lab) -> None:
        for v, offset in offsets_s.items():
            if offset or drift_ppm.get(v):
                lab.skew_clock(host_name(v), offset, drift_ppm.get(v, 0.0))

    return before


def clock_case(offset_ms: float, drift_ppm: float = 0.0, duration: float = 20.0) -> Case:
    drift = f", drifting +-{drift_ppm:g} ppm" if drift_ppm else ""
    return Case(f"clocks off by +-{offset_ms:g} ms{drift}", duration,
                before=_clocks({v: sign * offset_ms / 1e3 for v, sign in CLOCK_SIGNS.items()},
                               {v: sign * drift_ppm for v, sign in CLOCK_SIGNS.items()}),
                watch=((2, 1), (1, 0)))


# Two regimes in one run (tests/test_hosts.py): hosts 1 and 2 tens of ms off (a fleet whose
# NTP is poor), 3 and 4 half a second (hosts without NTP), with CLOCK_SIGNS' signs: 4 <- 3
# joins clocks a second apart, 2 <- 1 a tenth.
MIXED_OFFSETS_MS = {0: 0.0, 1: 50.0, 2: -50.0, 3: -500.0, 4: 500.0}


def mixed_clock_case(duration: float, during: Play | None = None) -> Case:
    return Case("clocks off by 50 and 500 ms", duration,
                before=_clocks({v: ms / 1e3 for v, ms in MIXED_OFFSETS_MS.items()}, {}),
                during=during, watch=((2, 1), (1, 0)))


def clock_row(metrics: dict[str, Any]) -> dict[str, Any]:
    """A row's clock columns: the largest offset a vessel measured, the largest left after
    its correction (ms), the warnings, and the messages its receivers rejected as from the
    future or off the schedule's clock."""
    clocks = metrics.get("clocks") or {}
    rejected = sum(
        n for v in metrics["neighbours"].values() for c in v["links"].values()
        for reason, n in (c.get("rejected") or {}).items() if reason in ("future", "clock"))
    return {
        "clock_ms": clocks.get("largest_offset_ms"),
        "residual_ms": clocks.get("largest_residual_ms"),
        "clock_warnings": len(clocks.get("warnings", [])),
        "future_or_clock": rejected,
    }


# the skews (a chrony-synchronised fleet's few ms, tens of ms, a host without NTP), a
# slow drift, and one beyond the correction's bound (common.network.clock.MAX_CORRECTION_S)
CLOCK_CASES = (clock_case(5.0), clock_case(50.0), clock_case(500.0),
               clock_case(20.0, 500.0, duration=30.0), clock_case(1000.0))

CASES = {
    c.name: c
    for c in [
        Case("no fault", watch=((1, 0), (3, 0))),
        Case("no fault, TCP", link="tcp", watch=((1, 0), (3, 0))),
        *_loss_cases(),
        *_delay_cases(),
        *_cut_cases(),
        *(Case(f"leader's host at {kbit} kbit/s{suffix}", before=_thin(kbit), link=link)
          for link, suffix in (("quic", ""), ("tcp", ", TCP")) for kbit in (640, 320, 160)),
        *(thin_case(kbit, percent) for kbit, percent in THIN_LINKS),
        *CLOCK_CASES,
    ]
}
