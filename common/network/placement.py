"""Where each process of a fleet runs: hosts, their addresses and every process's endpoint (pure).

A fleet file (TOML, read by ``launch/inputs/hosts_file.py``) places the scenario's vessels on
hosts::

    port = 7447               # launcher: port, observer: port + 1, router: port + 2,
                              # vessel v: port + 10 + v
    coordinator = "alpha"     # runs the launcher and the observer (default: the leader's host)
    zenoh = "peer"            # or "router": a router on the coordinator, vessels its clients
    lease_ms = 10000          # Zenoh's session lease on every link (optional)
    link = "quic"             # or "tcp": what carries the fleet's traffic between processes
    max_kbit_s = 32           # the most a vessel's state stream takes on one link (optional)

    [hosts.alpha]
    address = "10.0.0.1"      # what the other hosts dial to reach this one
    vessels = [0, 1]

    [hosts.bravo]
    address = "10.0.0.2"
    vessels = [2, 3, 4]

Every host reads the same file, so every process can work out every other's endpoint without
asking anyone: a vessel dials its in-neighbours (the graph's links, eq. 4's neighbour sets),
the launcher and the observer where they are. Ports are fixed by the file, not drawn at run
time, because a process on another machine cannot learn a port drawn here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flotilla.common.formation.graph import LEADER, Formation
from flotilla.common.network.access import LAUNCHER, OBSERVER, ROUTER, subject

LAUNCHER_OFFSET, OBSERVER_OFFSET, ROUTER_OFFSET, VESSEL_OFFSET = 0, 1, 2, 10
DEFAULT_PORT = 7447
ZENOH_MODES = ("peer", "router")
# quic: one QUIC connection per pair, the state streams in its unreliable datagrams, so that a
# lost packet delays nothing after it, and control traffic in its reliable streams; tcp: TCP
# (TLS in a secure fleet), where every later message waits for a lost one (docs/real-links.md)
LINK_KINDS = ("quic", "tcp")
DEFAULT_LINK = "quic"
QUIC_METADATA = "?mixed_rel=1"  # best-effort samples in datagrams, reliable ones in streams
MIN_LEASE_MS, MAX_LEASE_MS = 500, 3_600_000
_KEYS = {"port", "coordinator", "zenoh", "lease_ms", "observer", "fleet", "hosts", "link",
         "max_kbit_s"}
MAX_KBIT_S = 1e6
_HOST_KEYS = {"address", "vessels"}


class PlacementError(ValueError):
    """A fleet file that cannot describe this scenario's fleet; the message names the field."""


@dataclass(frozen=True)
class Host:
    name: str
    address: str
    vessels: tuple[int, ...]


@dataclass(frozen=True)
class Placement:
    """Every process of the fleet, on its host, with the port it listens on."""

    hosts: dict[str, Host]
    coordinator: str
    ports: Mapping[str, int]  # by subject (common.network.access)
    zenoh: str = "peer"
    lease_ms: int | None = None
    observer: bool = True
    fleet: str | None = None
    link: str = "tcp"  # LINK_KINDS; a fleet file's default is DEFAULT_LINK, loopback's tcp
    max_kbit_s: float | None = None  # per link (common.link.send_rate); None: no budget

    def host_of(self, vessel: int) -> str:
        return next(h.name for h in self.hosts.values() if vessel in h.vessels)

    def address(self, who: str) -> str:
        """The address of the host that runs process ``who`` (a subject of
        common.network.access)."""
        if who in (LAUNCHER, OBSERVER, ROUTER):
            return self.hosts[self.coordinator].address
        for h in self.hosts.values():
            if who in {subject(v) for v in h.vessels}:
                return h.address
        raise KeyError(who)

    def endpoint(self, who: str, tls: bool) -> str:
        """The Zenoh endpoint process ``who`` listens on: ``quic/`` (always TLS), or ``tls/``
        in a secure fleet and ``tcp/`` in an insecure one."""
        address = self.address(who)
        host = f"[{address}]" if ":" in address else address  # an IPv6 literal
        if self.link == "quic":
            return f"quic/{host}:{self.ports[who]}{QUIC_METADATA}"
        return f"{'tls' if tls else 'tcp'}/{host}:{self.ports[who]}"

    def subjects_on(self, host: str) -> list[str]:
        """The processes that run on ``host``: its vessels, and on the coordinator the
        launcher, the observer (if any) and, in router mode, the router."""
        out = [subject(v) for v in self.hosts[host].vessels]
        if host == self.coordinator:
            out.append(LAUNCHER)
            if self.observer:
                out.append(OBSERVER)
            if self.zenoh == "router":
                out.append(ROUTER)
        return out

    def addresses(self) -> dict[str, str]:
        """Every process's address by subject (the names a certificate must be valid for)."""
        return {s: self.address(s) for h in self.hosts for s in self.subjects_on(h)}


def _int(value: Any, field: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PlacementError(f"{field}: expected an integer, got {value!r}")
    if not lo <= value <= hi:
        raise PlacementError(f"{field}: {value} is outside [{lo}, {hi}]")
    return value


def _unknown(data: Mapping[str, Any], known: set[str], where: str) -> None:
    extra = sorted(set(data) - known)
    if extra:
        raise PlacementError(
            f"{where}: unknown field(s) {', '.join(extra)} (known: {', '.join(sorted(known))})"
        )


def parse_placement(data: Mapping[str, Any], formation: Formation) -> Placement:
    """Check a fleet file's table against the scenario's formation: every vessel on exactly one
    host, every port in range, the coordinator a host of the file."""
    _unknown(data, _KEYS, "fleet file")
    raw_hosts = data.get("hosts")
    if not isinstance(raw_hosts, Mapping) or not raw_hosts:
        raise PlacementError("hosts: expected at least one [hosts.NAME] table")
    hosts: dict[str, Host] = {}
    placed: dict[int, str] = {}
    for name, h in raw_hosts.items():
        where = f"hosts.{name}"
        if not name.replace("-", "").replace("_", "").isalnum():
            raise PlacementError(f"{where}: a host name is letters, digits, '-' and '_'")
        if not isinstance(h, Mapping):
            raise PlacementError(f"{where}: expected a table with address and vessels")
        _unknown(h, _HOST_KEYS, where)
        address = h.get("address")
        if not isinstance(address, str) or not address.strip() or any(c in address for c in "/ "):
            raise PlacementError(f"{where}.address: expected an IP address or a DNS name")
        raw_vessels = h.get("vessels", [])
        if not isinstance(raw_vessels, list):
            raise PlacementError(f"{where}.vessels: expected a list of vessel ids")
        vessels = []
        for v in raw_vessels:
            v = _int(v, f"{where}.vessels", 0, 10**9)
            if v not in formation.vessels:
                raise PlacementError(
                    f"{where}.vessels: vessel {v} is not in the scenario (vessels: "
                    f"{', '.join(map(str, formation.order))})"
                )
            if v in placed:
                raise PlacementError(
                    f"{where}.vessels: vessel {v} is already on host {placed[v]!r}"
                )
            placed[v] = name
            vessels.append(v)
        hosts[name] = Host(name, address.strip(), tuple(vessels))
    missing = [v for v in formation.order if v not in placed]
    if missing:
        raise PlacementError(
            f"hosts: vessel(s) {', '.join(map(str, missing))} are on no host"
        )
    coordinator = data.get("coordinator", placed[LEADER])
    if coordinator not in hosts:
        raise PlacementError(
            f"coordinator: {coordinator!r} is not a host of the file ({', '.join(hosts)})"
        )
    top = max(formation.order)
    port = _int(data.get("port", DEFAULT_PORT), "port", 1024, 65535 - VESSEL_OFFSET - top)
    zenoh = data.get("zenoh", "peer")
    if zenoh not in ZENOH_MODES:
        raise PlacementError(f"zenoh: expected one of {', '.join(ZENOH_MODES)}, got {zenoh!r}")
    lease = data.get("lease_ms")
    lease_ms = None if lease is None else _int(lease, "lease_ms", MIN_LEASE_MS, MAX_LEASE_MS)
    observer = data.get("observer", True)
    if not isinstance(observer, bool):
        raise PlacementError(f"observer: expected true or false, got {observer!r}")
    fleet = data.get("fleet")
    if fleet is not None and not isinstance(fleet, str):
        raise PlacementError(f"fleet: expected a string, got {fleet!r}")
    link = data.get("link", DEFAULT_LINK)
    if link not in LINK_KINDS:
        raise PlacementError(f"link: expected one of {', '.join(LINK_KINDS)}, got {link!r}")
    budget = data.get("max_kbit_s")
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int | float)
                               or not 0.0 < budget <= MAX_KBIT_S):
        raise PlacementError(f"max_kbit_s: expected a number in (0, {MAX_KBIT_S:g}], "
                             f"got {budget!r}")
    max_kbit_s = None if budget is None else float(budget)
    placement = Placement(hosts, coordinator, {}, zenoh, lease_ms, observer, fleet, link,
                          max_kbit_s)
    return Placement(hosts, coordinator, file_ports(placement, port), zenoh, lease_ms,
                     observer, fleet, link, max_kbit_s)


def file_ports(placement: Placement, port: int) -> dict[str, int]:
    """A fleet file's ports: the launcher on ``port``, the observer on ``port + 1``, the router
    on ``port + 2`` and vessel v on ``port + 10 + v``, so that a firewall rule can be written
    from the file alone."""
    offsets = {LAUNCHER: LAUNCHER_OFFSET, OBSERVER: OBSERVER_OFFSET, ROUTER: ROUTER_OFFSET}
    out = {}
    for h in placement.hosts.values():
        for v in h.vessels:
            out[subject(v)] = port + VESSEL_OFFSET + v
    for who, offset in offsets.items():
        out[who] = port + offset
    return out


def one_host(formation: Formation, ports: list[int], zenoh: str, observer: bool) -> Placement:
    """The whole fleet on this machine's loopback, on ``ports`` (drawn free at run time: the
    launcher's, the observer's, the router's, then one per vessel in the formation's order)."""
    vessels = tuple(formation.order)
    subjects = [LAUNCHER, OBSERVER, ROUTER, *(subject(v) for v in vessels)]
    if len(ports) != len(subjects):
        raise ValueError(f"expected {len(subjects)} ports, got {len(ports)}")
    return Placement(
        {"local": Host("local", "127.0.0.1", vessels)},
        "local",
        dict(zip(subjects, ports, strict=True)),
        zenoh,
        None,
        observer,
    )


def peer_links(
    placement: Placement, formation: Formation, vessel: int, tls: bool, presence: bool = False
) -> list[str]:
    """The endpoints vessel ``vessel`` dials in peer mode: its in-neighbours (whose state its
    law reads); with ``presence`` (the vessels sense each other: every follower hears every
    other's presence) a follower also dials every follower before it in the formation's order
    that is not one of them, so that each pair of followers is linked once; a follower that
    is not the leader's out-neighbour dials the leader too (it must hear the operator's
    accepted commands, mission/accepted, and may ask for the mission state); then the
    observer and the launcher (a Zenoh peer does not relay, so each must be linked to every
    vessel directly)."""
    dialled = list(formation.in_neighbours(vessel))
    if presence and vessel != LEADER:
        before = formation.followers[: formation.followers.index(vessel)]
        dialled += [u for u in before if u not in dialled]
    if vessel != LEADER and LEADER not in dialled:
        dialled.append(LEADER)
    out = [placement.endpoint(subject(j), tls) for j in dialled]
    if placement.observer:
        out.append(placement.endpoint(OBSERVER, tls))
    return [*out, placement.endpoint(LAUNCHER, tls)]
