"""Attacks on a fleet across the hosts of a network lab (tests/fleet_lab.py), made from inside
the lab's network: the attacks of tests/test_security.py and tests/test_hostile_peers.py, on the
paper's fleet in router mode (every vessel a client of the router on the coordinator's host,
over QUIC with mutual TLS), realtime.

The attacker is one process on vessel 3's host (``python -m tests.lab_attacks PLAN``, in that
host's network namespace): a host whose files were stolen, so it holds vessel 3's credentials
(its own access control switched off: a thief's config is its own business) and dials the
router as the real vessel 3 does. Over the run it makes, at once:

- *a forged leader without valid credentials*: sessions that show no certificate (TLS that
  trusts the fleet's CA), a ``leader`` certificate of another CA, and plain UDP to the router's
  QUIC port. Each must fail to open: the design counts them nowhere but in the attacker's own
  refusals (``refused``);
- *stolen vessel 3 credentials speaking for others*: puts on the leader's and vessel 1's state
  keys (the leader's live messages heard on the leader's key, which vessel 3 may hear, 20 m off
  and 1000 steps ahead) and a start time of 1e300 on the start key, about every 20 ms from
  before the start to the end. The router's access control holds vessel 3 to its own keys: it
  tells the thief of no subscriber on any other key (its egress rules), so a stock Zenoh never
  even sends those puts, and it drops them if sent (its ingress rules, what
  tests/test_security.py checks at a vessel). Counted as the thief's publishers' matching
  status (``matching``) and as nothing reaching any vessel;
- *implausible values on an allowed key*: vessel 3's own state key, which vessel 4 hears, at
  ``forge_hz``, cycling through a position of 1e30 m, a velocity of 1e6 m/s, a step 10 ahead
  (sent now, or sent 0.1 s ahead as if when that step is due: "ahead"), a sender's clock 100 s
  off, another vessel's message and bytes that do not parse. Vessel 4 counts each by its
  reason (``position``, ``velocity``, ``future`` for both steps ahead, ``clock``,
  ``wrong_vessel``, ``malformed``) on its link 4<-3, and nothing else may move: a rejected
  message that fed the link's report (common.link.send_rate) would cut vessel 3's send rate;
- *a fake start*: the start time of 1e300 above (vessel 3 may not put the start key);
- *a flood*: garbage on vessel 3's own state key at ``flood_hz`` within a window, far above the
  one message per step a vessel sends. Vessel 4's rate limit drops the excess unread (``rate``).
  The lab's hosts share the machine's cores, so the flood is paced (``flood_hz``) rather than
  as fast as a core can send: a flooder on a real host of its own takes none of the fleet's
  CPU, and an unpaced one here would load every vessel's host at once. What a flood costs the
  flooded vessel is benchmarks/bench_flood.py's.

``run_router`` runs the fleet once, quiet or attacked, and returns the merged metrics, every
vessel's stats and the attacker's report (tests/test_hosts.py, benchmarks/bench_netfaults.py).
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

STOLEN = 3  # the vessel whose host the attacker is on, and whose files it holds
# "ahead": a step 10 ahead sent when that step is due (its sender's clock 0.1 s ahead, within
# the skew the receiver allows), rejected as "future" too, but only by the plausibility check:
# the receiver's clock check passes it
FORGERIES = ("position", "velocity", "future", "clock", "wrong_vessel", "malformed", "ahead")
SPOOF_EVERY_S = 0.02
# forgeries are made from a leader's message at most this old: one older than the receiver's
# clock check allows (plausibility.CLOCK_SKEW_S) would be rejected as "clock" whatever else it says
FRESH_S = 0.1
ATTACKER_NICE = 10


@dataclass(frozen=True)
class Plan:
    """What the attacker does and with what; every time is seconds after the run's start."""

    fleet: str
    router: str  # the router's endpoint
    stolen_config: str  # vessel 3's Zenoh config, access control removed
    ca: str  # the fleet's CA certificate (a session that trusts it and shows no certificate)
    foreign_config: str  # a leader's config from another CA
    report: str  # where the attacker writes what it did (JSON)
    dt: float
    duration: float
    flood: tuple[float, float] = (2.0, 5.0)
    flood_hz: float = 2000.0
    forge: tuple[float, float] = (7.0, 13.0)
    forge_hz: float = 10.0
    forgeries: tuple[str, ...] = FORGERIES


@dataclass
class Report:
    refused: dict[str, str] = field(default_factory=dict)  # attempt: the error (or "OPENED")
    sent: dict[str, int] = field(default_factory=dict)
    matching: dict[str, bool] = field(default_factory=dict)  # the thief's publishers, by key
    start_heard: float | None = None


def _count(report: Report, what: str, n: int = 1) -> None:
    report.sent[what] = report.sent.get(what, 0) + n


def _attempts(plan: Plan, report: Report) -> None:
    """Sessions without the fleet's credentials, each of which must fail to open."""
    import tempfile

    from flotilla.agents import transport

    host_port = plan.router.split("/", 1)[1].split("?", 1)[0]
    with tempfile.TemporaryDirectory() as d:
        no_cert = Path(d) / "no-cert.json5"
        no_cert.write_text(json.dumps(
            {"transport": {"link": {"tls": {"root_ca_certificate": plan.ca}}}}))
        tries = {
            "no certificate": (plan.router, no_cert),
            "another CA's leader": (plan.router, Path(plan.foreign_config)),
            "plain udp": (f"udp/{host_port}", None),
        }
        for name, (endpoint, config) in tries.items():
            try:
                s = transport.open_session(
                    transport.ZenohOptions("client", (), (endpoint,), config))
            except transport.TransportError as exc:
                report.refused[name] = str(exc).splitlines()[0][:200]
            else:
                report.refused[name] = "OPENED"
                transport.close_session(s)


def _forgery(kind: str, heard: Any, period: int, seq: int, dt: float) -> bytes:
    """A message on vessel 3's key, implausible in one way, from the leader's newest."""
    from flotilla.common.wire.compact import encode_compact

    if kind == "malformed":
        return b"\x93not a state message"
    m = heard._replace(vessel=STOLEN)
    _, y, psi = m.pose
    if kind == "position":
        m = m._replace(pose=(1e30, y, psi))
    elif kind == "velocity":
        m = m._replace(qd=(1e6, 0.0, 0.0))
    elif kind == "future":
        m = m._replace(step=m.step + 10)  # the compact layout's time is its step's
    elif kind == "ahead":
        m = m._replace(step=m.step + 10, sent_wall=m.sent_wall + 10 * dt)
    elif kind == "clock":
        m = m._replace(sent_wall=m.sent_wall + 100.0)
    elif kind == "wrong_vessel":
        m = m._replace(vessel=2)
    return encode_compact(m, period, seq)


def _session(plan: Plan) -> Any:
    """A client of the router with vessel 3's stolen files (the router may not listen yet)."""
    from flotilla.agents import transport

    opts = transport.ZenohOptions("client", (), (plan.router,), Path(plan.stolen_config))
    deadline = time.monotonic() + 120.0
    while True:
        try:
            return transport.open_session(opts)
        except transport.TransportError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def attack(plan: Plan) -> Report:
    import zenoh

    from flotilla.agents import transport
    from flotilla.common.wire import keys
    from flotilla.common.wire.compact import decode_compact, encode_compact
    from flotilla.common.wire.messages import MessageError, decode_float, encode_float

    report = Report()
    attempts = threading.Thread(target=_attempts, args=(plan, report), daemon=True)
    attempts.start()
    # two sessions with the stolen files: one hears what vessel 3 may hear (the start, the
    # leader's state), one sends; the sender's publishers then match only the subscribers the
    # router tells it of, not the listener's
    ears, thief = _session(plan), _session(plan)
    try:
        f = plan.fleet
        start_sub = transport.subscribe_latest(ears, keys.start_key(f), 1)
        heard_sub = transport.subscribe_latest(ears, keys.state_key(f, 0), 8)
        pubs = {
            "leader": thief.declare_publisher(keys.state_key(f, 0)),
            "vessel 1": thief.declare_publisher(keys.state_key(f, 1)),
            "start": thief.declare_publisher(keys.start_key(f)),
        }
        # what vessel 3 may send: delivered, so every forgery must arrive to be counted
        own = thief.declare_publisher(keys.state_key(f, STOLEN),
                                      congestion_control=zenoh.CongestionControl.BLOCK,
                                      reliability=zenoh.Reliability.RELIABLE)
        flood = thief.declare_publisher(keys.state_key(f, STOLEN))
        start: float | None = None
        newest: Any = None
        next_forge, next_flood, forged = 0.0, 0.0, 0
        matched_at: float | None = None
        give_up = time.time() + 180.0  # no start heard: the fleet never started
        while (time.time() < give_up if start is None
               else time.time() < start + plan.duration + 1.0):
            for payload in transport.take_payloads(start_sub):
                try:
                    value = decode_float(payload)
                except MessageError:
                    continue
                if start is None and abs(value - time.time()) < 600:
                    start = report.start_heard = value
            for payload in transport.take_payloads(heard_sub):
                try:
                    newest = decode_compact(payload, plan.dt)
                except MessageError:
                    continue
            now = time.time()
            t = -1.0 if start is None else now - start
            pubs["start"].put(encode_float(1e300))
            _count(report, "start")
            if newest is not None:
                m, period, seq = newest
                x, y, psi = m.pose
                fake = m._replace(step=m.step + 1000, pose=(x + 20.0, y, psi))
                pubs["leader"].put(encode_compact(fake, period, seq + 1))
                pubs["vessel 1"].put(encode_compact(fake._replace(vessel=1), period, seq + 1))
                _count(report, "spoofed leader")
                _count(report, "spoofed vessel 1")
            if plan.flood[0] <= t < plan.flood[1]:
                next_flood = max(next_flood, now - 0.02)  # a late loop catches up, a bit
                while next_flood <= now:
                    flood.put(b"\x93flood")
                    _count(report, "flood")
                    next_flood += 1.0 / plan.flood_hz
            fresh = newest is not None and now - newest[0].sent_wall < FRESH_S
            if plan.forge[0] <= t < plan.forge[1] and fresh and now >= next_forge:
                kind = plan.forgeries[forged % len(plan.forgeries)]
                m, period, seq = newest
                own.put(_forgery(kind, m, period, seq, plan.dt))
                _count(report, kind)
                forged += 1
                next_forge = now + 1.0 / plan.forge_hz
            if matched_at is None and t > 1.0:
                matched_at = t
                report.matching = {k: transport.has_subscribers(p) for k, p in pubs.items()}
                report.matching["vessel 3"] = transport.has_subscribers(own)
            time.sleep(SPOOF_EVERY_S if not plan.flood[0] <= t < plan.flood[1] else 0.001)
    finally:
        transport.close_session(thief)
        transport.close_session(ears)
    attempts.join(30.0)
    return report


def main(argv: list[str]) -> int:
    plan = Plan(**{k: tuple(v) if isinstance(v, list) else v
                   for k, v in json.loads(Path(argv[0]).read_text()).items()})
    report = attack(plan)
    Path(plan.report).write_text(json.dumps(asdict(report), indent=1) + "\n")
    return 0


# -- the harness's side -----------------------------------------------------------------------


def rate_cuts(stats: dict[str, Any], after: float = 0.0) -> int:
    """How often a vessel cut its send rate (common.link.send_rate) at or after simulated time
    ``after``; 0 where its stats carry no rates."""
    rates = (stats.get("sent") or {}).get("rates") or []
    return sum(1 for (_, r0), (t1, r1) in itertools.pairwise(rates)
               if t1 >= after and r1 < r0)


@dataclass
class RouterRun:
    metrics: dict[str, Any]
    stats: dict[int, dict[str, Any]]  # every vessel's DIR/vessels/<id>.json
    attack: dict[str, Any] | None  # the attacker's report (None: a quiet run)

    def rejected(self, link: str) -> dict[str, int]:
        """What a vessel rejected on one of its links, by reason ("4<-3")."""
        follower = int(link.split("<-")[0])
        return dict(self.stats[follower]["links"][link]["rejected"])

    def row(self, name: str) -> dict[str, Any]:
        m = self.metrics
        return {
            "case": name,
            "settle_s": m["settle_time_s"],
            "final_mm": round(m["final_error_m"] * 1000, 1),
            "converged": m["converged"],
            "rejected_4<-3": self.rejected("4<-3"),
            "bad_messages": {v: s["bad_messages"] for v, s in sorted(self.stats.items())},
            "rate_cuts": {v: rate_cuts(s) for v, s in sorted(self.stats.items())},
            "deadline_misses": {v: s["deadline_misses"] for v, s in sorted(self.stats.items())},
            "attack": None if self.attack is None else {
                "sent": self.attack["sent"], "matching": self.attack["matching"],
                "refused": sorted(self.attack["refused"])},
        }


def run_router(lab: Any, work: Path, duration: float, attacked: bool,
               flood: tuple[float, float] = (2.0, 5.0), flood_hz: float = 2000.0,
               forge: tuple[float, float] | None = None,
               forgeries: tuple[str, ...] = FORGERIES) -> RouterRun:
    """The paper's fleet across the lab's hosts in router mode (realtime, secure), quiet or
    under every attack of the module docstring at once."""
    from flotilla.agents.vessel_log import read_stats
    from flotilla.common.scenario.parse import parse_scenario
    from flotilla.launch.inputs.hosts_file import load_placement
    from flotilla.launch.security.credentials import CA_FILE, write_fleet
    from tests.cli_helpers import ROOT, variant
    from tests.conftest import scenario_data
    from tests.fleet_lab import LabFleet, host_name

    work.mkdir(parents=True, exist_ok=True)
    scenario = variant(work, "paper", duration=duration, network={"compensate": False})
    vessels = [0, 1, 2, 3, 4]
    fleet = LabFleet(lab, scenario, vessels, work / "run", zenoh="router")
    data = scenario_data("paper") | {"duration": duration}
    sc = parse_scenario(data, "paper")
    placement = load_placement(fleet.fleet_file, sc.formation)
    fleet_name = placement.fleet or sc.name
    attacker = None
    plan = None
    if attacked:
        home = fleet.keys / host_name(STOLEN)
        stolen = home / f"vessel-{STOLEN}.json5"
        doc = json.loads(stolen.read_text())
        doc.pop("access_control")
        thief = work / "thief.json5"
        thief.write_text(json.dumps(doc))
        foreign = write_fleet(work / "foreign", sc.formation, fleet_name)["leader"].config
        plan = Plan(fleet_name, placement.endpoint("router", tls=True), str(thief),
                    str(home / CA_FILE), str(foreign), str(work / "attack.json"), sc.dt,
                    duration, flood, flood_hz, forge or (7.0, duration - 3.0), 10.0, forgeries)
        plan_file = work / "plan.json"
        plan_file.write_text(json.dumps(asdict(plan)))
    try:
        fleet.start()
        if plan is not None:
            log = (work / "attacker.log").open("w")
            # the lab's hosts share the machine's cores: the attacker takes what the fleet
            # leaves, as one on a host of its own would take none of the fleet's CPU
            attacker = lab.popen(host_name(STOLEN),
                                 ["nice", "-n", str(ATTACKER_NICE), sys.executable, "-m",
                                  "tests.lab_attacks", str(plan_file)],
                                 stdout=log, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        fleet.wait_started()
        codes = fleet.wait(timeout=duration + 90)
        if any(c != 0 for c in codes.values()):
            raise RuntimeError(f"router run: launchers ended with {codes}\n{fleet.logs()}")
        metrics = fleet.merge()
        report = None
        if attacker is not None:
            attacker.wait(60)
            if attacker.returncode != 0:
                raise RuntimeError(f"the attacker exited {attacker.returncode}:\n"
                                   f"{(work / 'attacker.log').read_text()[-2000:]}")
            report = json.loads((work / "attack.json").read_text())
    finally:
        for p in [*fleet.launchers.values(), *([attacker] if attacker is not None else [])]:
            if p.poll() is None:
                p.kill()
    stats = {}
    for v in vessels:
        s = read_stats(fleet.out(v), v)
        assert s is not None, f"no stats of vessel {v}"
        stats[v] = s
    return RouterRun(metrics, stats, report)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
