"""Who may publish and subscribe to what in a fleet: Zenoh access control from the graph (pure).

Every process of a secure run is identified by the common name of its TLS certificate
(:func:`subject`). Its rights follow from what it does, so that nothing else is allowed:

* vessel i puts only its own state, telemetry and progress, and declares only its own alive
  token; it subscribes to its in-neighbours' state (the inputs of its law), its out-neighbours'
  progress (lockstep flow control), the start key, and the fleet's alive tokens (to tell a lost
  neighbour from a late one: who is up is no secret inside the fleet);
* in realtime vessel i tells each in-neighbour j what it heard of j's stream (i/hears/j) and
  hears what its out-neighbours heard of its own (o/hears/i): each sender's rate follows its
  receivers (common.link.send_rate);
* where the vessels sense each other (``presence``: the scenario's safety filter is on), a
  follower also puts its own presence and asks, and subscribes to every follower's presence,
  asks and progress (in lockstep one asks for a presence it lost, from those whose progress
  says they sent it, agents.lockstep); every follower then links to every other
  (common.network.topology). The leader puts its own presence (a real leader is sensed by
  every follower; a virtual one never puts it, and no follower subscribes to it then) and
  subscribes to every follower's asks and progress (it sends its presence again, and lingers
  until they have sensed the last instant); it senses no one, so it neither asks nor hears a
  presence;
* the observer subscribes (every telemetry, every alive token), declares its own token and may
  query the mission state (below), nothing else;
* the launcher alone puts the start time; it subscribes to every progress and alive token;
* in realtime vessel i puts its own clock requests (i/clock) and hears only the replies to it
  (i/clock_reply), which the launcher alone may put (common.network.clock);
* a router (``--zenoh router``) relays what the others may send and receive;
* with the ROS 2 view (``ros2``), the observer also puts the view's topics and a ROS 2 bridge
  (subject ``ros2``, e.g. zenoh-bridge-ros2dds) may subscribe to them, and to nothing else;
* the operator (subject ``operator``, in every fleet) alone may query the command key, the
  leader alone answers it (its queryable) and the mission state key, and alone puts the
  accepted commands; every follower and the observer subscribe to those, and every follower
  and the observer may query the state (a follower that comes back, an observer that starts
  late or missed an announcement: observer.process). No one else may command: a command query
  from any other certificate is dropped on arrival by the leader (and by the router), so it
  never reaches the leader's queryable, and the querier hears nothing.

The result is the ``access_control`` section of a Zenoh config, default deny, enforced by the
process that *receives* a message (ingress) and by the one that sends it (egress): a peer holding
vessel 3's certificate that puts on vessel 1's state key is dropped by every honest receiver,
whatever its own config says.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from flotilla.common.formation.graph import LEADER, Formation
from flotilla.common.ros2.topics import topic_patterns
from flotilla.common.wire import keys

LAUNCHER = "launcher"
OBSERVER = "observer"
OPERATOR = "operator"
ROUTER = "router"
ROS2 = "ros2"


def subject(vessel: int) -> str:
    """The certificate common name of a vessel's process (the leader is vessel 0)."""
    return "leader" if vessel == LEADER else f"vessel-{vessel}"


@dataclass(frozen=True)
class Grant:
    """What one subject may do; every field is a tuple of Zenoh key expressions."""

    subject: str
    put: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()  # liveliness subscriptions (and their history queries)
    query: tuple[str, ...] = ()  # what it may ask (Zenoh get), and hear the replies of
    queryable: tuple[str, ...] = ()  # what it may answer (declare a queryable on, reply on)


def grants(
    formation: Formation,
    fleet: str,
    observed: bool = True,
    router: bool = False,
    ros2: bool = False,
    presence: bool = False,
) -> list[Grant]:
    """One grant per process of the fleet: its vessels, the launcher, the observer (if
    ``observed``), the router (if ``router``: vessels as its clients) and a ROS 2 bridge (if
    ``ros2``: the observer publishes the ROS 2 view); with ``presence``, the vessels sense
    each other."""
    every_alive = keys.alive_key(fleet, "*")
    accepted, state = keys.accepted_key(fleet), keys.mission_state_key(fleet)
    out = []
    for v in formation.order:
        senses = presence and v != LEADER
        leads = v == LEADER
        progress = (
            (keys.progress_key(fleet, "*"),) if presence
            else tuple(keys.progress_key(fleet, j) for j in formation.out_neighbours(v))
        )
        out.append(
            Grant(
                subject(v),
                put=(
                    keys.state_key(fleet, v),
                    keys.telemetry_key(fleet, v),
                    keys.progress_key(fleet, v),
                    *(keys.hears_key(fleet, v, j) for j in formation.in_neighbours(v)),
                    *((keys.presence_key(fleet, v),) if presence else ()),
                    *((keys.ask_key(fleet, v),) if senses else ()),
                    keys.clock_key(fleet, v),
                    *((accepted,) if leads else ()),
                ),
                token=(keys.alive_key(fleet, v),),
                subscribe=(
                    *(keys.state_key(fleet, j) for j in formation.in_neighbours(v)),
                    *(keys.hears_key(fleet, o, v) for o in formation.out_neighbours(v)),
                    *progress,
                    *((keys.presence_key(fleet, "*"),) if senses else ()),
                    *((keys.ask_key(fleet, "*"),) if presence else ()),
                    keys.start_key(fleet),
                    keys.clock_reply_key(fleet, v),
                    *(() if leads else (accepted,)),
                ),
                watch=(every_alive,),
                query=() if leads else (state,),
                queryable=(keys.command_key(fleet), state) if leads else (),
            )
        )
    out.append(
        Grant(
            LAUNCHER,
            put=(keys.start_key(fleet),
                 *(keys.clock_reply_key(fleet, v) for v in formation.order)),
            subscribe=(keys.progress_key(fleet, "*"), keys.clock_key(fleet, "*")),
            watch=(every_alive, keys.observer_key(fleet)),
        )
    )
    view = tuple(keys.ros2_key(fleet, t) for t in topic_patterns()) if ros2 else ()
    if observed or ros2:
        out.append(
            Grant(
                OBSERVER,
                put=view,
                token=(keys.observer_key(fleet),),
                subscribe=(keys.telemetry_key(fleet, "*"), accepted),
                watch=(every_alive,),
                query=(state,),  # the mission so far: never the command key
            )
        )
    out.append(Grant(OPERATOR, query=(keys.command_key(fleet),)))
    if ros2:
        out.append(Grant(ROS2, subscribe=view))
    if router:
        # A router relays: on the link to it, everything the fleet sends in either direction.
        # Its own ingress rules (the grants above, per client) are what hold each vessel to
        # its keys; a vessel cannot tell who, behind the router, sent a sample.
        out.append(
            Grant(
                ROUTER,
                put=_union(g.put for g in out),
                token=_union(g.token for g in out),
                subscribe=_union(g.subscribe for g in out),
                watch=_union(g.watch for g in out),
                query=_union(g.query for g in out),
                queryable=_union(g.queryable for g in out),
            )
        )
    return out


def linked(
    formation: Formation, fleet_grants: list[Grant], who: str, presence: bool = False
) -> list[Grant]:
    """The grants of the processes that ``who`` links to: for a vessel, its in- and
    out-neighbours and the launcher, observer and router (and the leader, the operator);
    the leader and every follower link to each other (the operator's accepted commands and
    the mission state, common.network.topology); for those, everyone. With
    ``presence`` (the vessels sense each other) a follower also links to every other follower.

    A vessel's access control names only them, so any other certificate of the fleet (vessel 3's
    at vessel 1's endpoint) gets the default: nothing at all. It also keeps each config as small
    as the vessel's degree, not the fleet's size.
    """
    vessels = {subject(v): v for v in formation.order}
    if who not in vessels:
        return list(fleet_grants)
    v = vessels[who]
    near = {subject(j) for j in (*formation.in_neighbours(v), *formation.out_neighbours(v))}
    if presence and v != LEADER:
        near |= {subject(j) for j in formation.followers}
    if v == LEADER:
        near.add(OPERATOR)  # the operator dials the leader (or the router), never a follower
        near |= {subject(j) for j in formation.followers}  # they hear mission/accepted
    else:
        near.add(subject(LEADER))  # it dials the leader for mission/accepted (topology)
    return [g for g in fleet_grants if g.subject in near
            or (g.subject not in vessels and g.subject != OPERATOR)]


def _union(groups: Iterable[tuple[str, ...]]) -> tuple[str, ...]:
    return tuple(dict.fromkeys(e for g in groups for e in g))


# Zenoh message kinds, grouped by what they mean for a subject S on the link to S.
_SENDS = ("put",)  # S sends data
_TOKENS = ("liveliness_token",)
_ASKS = ("declare_subscriber",)  # S asks to be sent data
_WATCHES = ("declare_liveliness_subscriber", "liveliness_query")
_QUERIES = ("query",)  # S asks a question
_ANSWERS = ("declare_queryable", "reply")  # S offers answers, and gives them


def _rule(
    rid: str, messages: tuple[str, ...], flow: str, key_exprs: tuple[str, ...]
) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(key_exprs),
    }


def intersects(a: str, b: str) -> bool:
    """Whether two key expressions of the fleet's layout (``*`` for a whole chunk, no ``**``)
    match a common key."""
    ca, cb = a.split("/"), b.split("/")
    return len(ca) == len(cb) and all(x == y or "*" in (x, y) for x, y in zip(ca, cb, strict=True))


def _asked(exprs: tuple[str, ...], offered: tuple[str, ...]) -> tuple[str, ...]:
    """The expressions in ``exprs`` that match something in ``offered``."""
    return tuple(dict.fromkeys(e for e in exprs if any(intersects(e, o) for o in offered)))


def access_control(
    fleet_grants: list[Grant], linked_grants: list[Grant] | None = None
) -> dict[str, Any]:
    """The ``access_control`` config section of a process linked to the subjects of
    ``linked_grants`` (default: all of ``fleet_grants``).

    On the link to subject S, a process accepts (ingress) S's puts and tokens only on what S may
    publish and S's subscriptions only on what S may receive; it sends (egress) S data only on
    what S may receive and asks S only for what S may publish. Anything else is denied.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    # Zenoh allows a message when a rule's key expression *includes* the message's; a wildcard
    # subscription (the launcher's flotilla/<fleet>/*/progress) is not included in vessel 3's
    # flotilla/<fleet>/3/progress, so asking S for data is allowed on every subscription of the
    # fleet that can match something S publishes.
    every_sub = tuple(e for g in fleet_grants for e in g.subscribe)
    every_watch = tuple(e for g in fleet_grants for e in g.watch)
    every_query = tuple(e for g in fleet_grants for e in g.query)
    for g in fleet_grants if linked_grants is None else linked_grants:
        s = g.subject
        candidates = [
            (f"{s}/in-put", _SENDS, "ingress", g.put),
            (f"{s}/in-token", _TOKENS, "ingress", g.token),
            (f"{s}/in-sub", _ASKS, "ingress", g.subscribe),
            (f"{s}/in-watch", _WATCHES, "ingress", g.watch),
            (f"{s}/out-put", _SENDS, "egress", g.subscribe),
            (f"{s}/out-token", _TOKENS, "egress", g.watch),
            (f"{s}/out-sub", _ASKS, "egress", _asked(every_sub, g.put)),
            (f"{s}/out-watch", _WATCHES, "egress", _asked(every_watch, g.token)),
            # a query goes in from S, and its replies (and where to ask: the queryables)
            # go out to S, only on what S may ask; S's queryables and replies come in, and
            # the fleet's queries go out to S, only on what S may answer
            (f"{s}/in-query", _QUERIES, "ingress", g.query),
            (f"{s}/in-answer", _ANSWERS, "ingress", g.queryable),
            (f"{s}/out-answer", _ANSWERS, "egress", g.query),
            (f"{s}/out-query", _QUERIES, "egress", _asked(every_query, g.queryable)),
        ]
        mine = [_rule(*c) for c in candidates if c[3]]  # Zenoh rejects an empty key_exprs
        rules += mine
        subjects.append({"id": s, "cert_common_names": [s]})
        policies.append({"id": s, "rules": [r["id"] for r in mine], "subjects": [s]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
