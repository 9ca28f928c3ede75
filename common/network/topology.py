"""Who listens where and who dials whom on the fleet's Zenoh network (pure).

From a placement (every process's endpoint, ``placement.py``) and the Zenoh mode:

* peer: every vessel listens on its own endpoint and dials its in-neighbours (the graph's
  links; where the vessels sense each other, a follower also every follower before it in the
  formation's order, for a link between every two of them), the leader (every follower: the
  operator's accepted commands), the observer and the launcher;
  the launcher and the observer listen on theirs (the observer also dials the launcher). A
  Zenoh peer does not relay, so each of these links is direct, and a vessel opens them as it
  opens its session, before its first step.
* router: a router listens on its endpoint and every other process is its client.

The result is plain data; the launcher turns it into each process's command line.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from flotilla.common.formation.graph import Formation
from flotilla.common.network.access import LAUNCHER, OBSERVER, ROUTER, subject
from flotilla.common.network.placement import Placement, peer_links


@dataclass(frozen=True)
class ZenohSession:
    """How one process joins the network: its Zenoh mode, the endpoints it listens on and
    those it dials."""

    mode: str  # "peer" or "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()


@dataclass(frozen=True)
class Topology:
    """Every session of the fleet that the launcher of one host needs to know."""

    vessels: Mapping[int, ZenohSession]  # the local vessels only, in the order asked for
    launcher: ZenohSession
    observer: ZenohSession
    router: str | None  # the router's listen endpoint (router mode), else None


def topology(
    placement: Placement,
    formation: Formation,
    zenoh_mode: str,
    tls: bool,
    local: Iterable[int],
    presence: bool = False,
) -> Topology:
    """The sessions of the vessels ``local`` (those of this host), of the launcher and of the
    observer, in ``zenoh_mode`` ("peer" or "router"); ``tls`` picks ``tls/`` endpoints over
    ``tcp/``; ``presence``: the vessels sense each other (common.network.placement.peer_links).
    """
    if zenoh_mode == "router":
        router = placement.endpoint(ROUTER, tls)
        client = ZenohSession("client", connect=(router,))
        return Topology({v: client for v in local}, client, client, router)
    if zenoh_mode != "peer":
        raise ValueError(f"unknown Zenoh mode {zenoh_mode!r}: expected peer or router")
    launcher = placement.endpoint(LAUNCHER, tls)
    vessels = {
        v: ZenohSession(
            "peer",
            listen=(placement.endpoint(subject(v), tls),),
            connect=tuple(peer_links(placement, formation, v, tls, presence)),
        )
        for v in local
    }
    observer = ZenohSession("peer", (placement.endpoint(OBSERVER, tls),), (launcher,))
    return Topology(vessels, ZenohSession("peer", listen=(launcher,)), observer, None)
