"""Thin Zenoh layer shared by the vessel, leader and observer processes.

Everything here is plumbing: open a session whose links are exactly the ones we ask for, publish a
state stream, subscribe, and track which processes are alive. What the bytes mean is the business
of ``common.wire.messages``; who connects to whom is decided by the caller from the communication
graph.

Zenoh behaviour this module relies on (eclipse-zenoh 1.10):

* Links mirror the graph only because scouting is off: with gossip on, a peer learns its
  neighbour's neighbours and auto-connects to them, which silently turns any graph into a full
  mesh. A Zenoh link is bidirectional: once a follower has connected to a neighbour, data can
  flow both ways, so direction comes only from who subscribes to what.
* Peers do not relay between two other peers, and neither does a router (observed with 1.10.2):
  samples and liveliness tokens reach only the sessions directly linked to their origin. A
  *client* session, in contrast, is served by the peer or router it is linked to.
  ``routing.peer.mode`` is gone in 1.10: a config file may still carry it, but Zenoh only warns
  that it is deprecated and has no effect, so there is nothing to configure for this.
* Callback subscribers run in "background" mode: they live until undeclared or until the session
  closes, whatever happens to the returned object. zenoh-python feeds each one from its own
  non-daemon Python thread, so a process that exits without closing its session hangs forever at
  interpreter shutdown. Use :func:`session_scope` (or close the session in a ``finally``).
* Zenoh's docs forbid calling the Zenoh API or blocking from inside a callback; keep callbacks
  short and hand work to another thread if needed. An exception raised in a callback is printed
  to stderr and the subscription carries on.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import socket
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

MODES = ("peer", "client", "router")

# A vessel's in-neighbours may come up after it, and may restart: retry fast at first so a late
# neighbour is linked within a fraction of a second, but cap the period so a neighbour that is
# gone for good costs at most one loopback connect attempt every two seconds.
CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}

# Zenoh cannot retry a client's connection in the background (a client is useless without its
# single link, so zenoh.open blocks until it is up); -1 would block forever, so bound the wait
# and fail with a clear error instead.
CLIENT_CONNECT_TIMEOUT_MS = 5000

# One worker thread per pool of Zenoh's runtime instead of one per core: a vessel process moves one
# small message per step in each direction, and every extra thread is another wake-up per step on
# a machine shared by a hundred such processes (measured: ~115 -> ~100 us of CPU per step). Set
# ZENOH_RUNTIME yourself to override it.
SMALL_RUNTIME = (
    "(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (worker_threads: 1), "
    "rx: (worker_threads: 1), net: (worker_threads: 1))"
)

# Zenoh error strings end with the Rust source location of the failure, noise for our users.
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_ENDPOINT = re.compile(r"\b[a-z][a-z0-9-]*/\S+?:\d+")


Polled = zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]  # a subscription read by polling


class TransportError(Exception):
    """A Zenoh session could not be configured or opened; the message says why."""


@dataclass(frozen=True)
class ZenohOptions:
    """How one process joins the Zenoh network (mirrors the flags of Zenoh's example programs)."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    lease_ms: int | None = None  # Zenoh's default (10 s) when None
    # (key, Hz): at most Hz puts a second on the key from any one link, the rest dropped by
    # Zenoh as they arrive (ingress_limits); () for none
    ingress: tuple[tuple[str, float], ...] = ()


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--mode/-m``, ``--connect/-e``, ``--listen/-l`` and ``--config/-c`` to ``parser``."""
    # Same spellings, dests and metavars as zenoh-python's examples/common, so anyone used to
    # z_pub/z_sub can drive our processes the same way.
    parser.add_argument(
        "--mode", "-m", dest="mode", choices=MODES, type=str, help="The zenoh session mode."
    )
    parser.add_argument(
        "--connect",
        "-e",
        dest="connect",
        metavar="ENDPOINT",
        action="append",
        type=str,
        help="Endpoints to connect to (repeatable).",
    )
    parser.add_argument(
        "--listen",
        "-l",
        dest="listen",
        metavar="ENDPOINT",
        action="append",
        type=str,
        help="Endpoints to listen on (repeatable).",
    )
    parser.add_argument(
        "--config", "-c", dest="config", metavar="FILE", type=str, help="A configuration file."
    )


def options_from_args(ns: argparse.Namespace) -> ZenohOptions:
    """Turn the namespace filled by :func:`add_zenoh_arguments` into :class:`ZenohOptions`."""
    # action="append" leaves None, not [], when a flag is absent.
    return ZenohOptions(
        mode=ns.mode or "peer",
        listen=tuple(ns.listen or ()),
        connect=tuple(ns.connect or ()),
        config_file=Path(ns.config) if ns.config else None,
        lease_ms=getattr(ns, "lease_ms", None),
    )


def insecure_warning(opts: ZenohOptions) -> str | None:
    """The warning a process started without a config file prints: its links are whatever its
    endpoints say (plain tcp/ unless told otherwise), with no authentication or access control."""
    if opts.config_file is not None:
        return None
    return (
        "warning: no --config: no authentication, no access control, no encryption (make "
        "credentials with `flotilla keys`)"
    )


def _clean(error: BaseException) -> str:
    return _RUST_LOCATION.sub("", str(error)).strip()


def _describe(opts: ZenohOptions) -> str:
    return f"mode={opts.mode}, listen={list(opts.listen)}, connect={list(opts.connect)}"


KEEP_ALIVES = 20  # per lease: at 50 % loss all of them are lost once in a million leases


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as e:
        raise TransportError(f"invalid Zenoh setting {key}={value!r}: {_clean(e)}") from e


def build_config(opts: ZenohOptions) -> zenoh.Config:
    """Zenoh config for ``opts``: the config file (if any) overridden by our invariants.

    Raises :class:`TransportError` on an unreadable file, an unknown mode or a malformed endpoint.
    """
    if opts.mode not in MODES:
        raise TransportError(f"unknown Zenoh mode {opts.mode!r}; expected one of {MODES}")
    if opts.config_file is not None:
        try:
            config = zenoh.Config.from_file(opts.config_file)
        except zenoh.ZError as e:
            raise TransportError(
                f"cannot load Zenoh config file {opts.config_file}: {_clean(e)}"
            ) from e
    else:
        config = zenoh.Config()

    _insert(config, "mode", opts.mode)
    # Without a file, an empty tuple must mean "none": Zenoh's defaults would otherwise listen on
    # tcp/[::]:0 (peer) or tcp/[::]:7447 (router), i.e. on every interface. With a file, the file
    # is authoritative for whatever the command line leaves unsaid.
    if opts.listen or opts.config_file is None:
        _insert(config, "listen/endpoints", list(opts.listen))
    if opts.connect or opts.config_file is None:
        _insert(config, "connect/endpoints", list(opts.connect))

    # Shared memory would add two watchdog threads to every process, for payloads of a few
    # hundred bytes that a loopback socket carries as fast.
    _insert(config, "transport/shared_memory/enabled", False)

    # The only links must be the ones we connect explicitly (see the module docstring).
    _insert(config, "scouting/multicast/enabled", False)
    _insert(config, "scouting/gossip/enabled", False)

    # A listen endpoint we cannot bind is fatal: followers would wait for us forever.
    _insert(config, "listen/timeout_ms", 0)
    _insert(config, "listen/exit_on_failure", True)

    if opts.mode == "client":
        _insert(config, "connect/timeout_ms", CLIENT_CONNECT_TIMEOUT_MS)
        _insert(config, "connect/exit_on_failure", True)
    else:
        # Non-zero timeout + exit_on_failure=false makes Zenoh spawn a background connector per
        # endpoint that retries until it succeeds (and again whenever the link drops), so
        # processes may start in any order. -1 = no deadline.
        _insert(config, "connect/timeout_ms", -1)
        _insert(config, "connect/exit_on_failure", False)
    _insert(config, "connect/retry", CONNECT_RETRY)
    if opts.lease_ms is not None:
        _insert(config, "transport/link/tx/lease", opts.lease_ms)
    # keep-alives go out lease / KEEP_ALIVES apart on an idle link; Zenoh's default 4 would let
    # a lossy link close a session: over QUIC's datagrams, at 30 % loss, four in a row are all
    # lost with a chance of 0.8 % per lease
    _insert(config, "transport/link/tx/keep_alive", KEEP_ALIVES)
    if opts.ingress:
        _insert(config, "downsampling", ingress_limits(opts.ingress))
    return config


def ingress_limits(limits: tuple[tuple[str, float], ...]) -> list[dict[str, Any]]:
    """Zenoh's ``downsampling`` section that caps the puts on each key at its Hz, per link, on
    arrival: what a flood on the key costs the receiver is then Zenoh's decoding of it, not its
    routing and delivery (benchmarks/bench_flood.py). Zenoh passes a put only once 1/Hz has gone
    by since the last one it passed on that link and key: of samples that arrive together (a
    batch after a stall) it keeps the *oldest*, so a cap meant for a flood must stay well above
    the stream's own rate."""
    return [{
        "id": "ingress-limits",
        "flows": ["ingress"],
        "messages": ["put"],
        "rules": [{"key_expr": key, "freq": float(hz)} for key, hz in limits],
    }]


def _open_error(error: zenoh.ZError, opts: ZenohOptions) -> TransportError:
    message = _clean(error)
    if "address already in use" in message.lower() or "os error 98" in message:
        named = [ep for ep in opts.listen if ep in message]
        found = _ENDPOINT.search(message)
        endpoint = named[0] if named else (found.group(0) if found else "a listen endpoint")
        return TransportError(
            f"cannot listen on {endpoint}: address already in use "
            f"(is another vessel or an old run still bound to that port?)"
        )
    return TransportError(f"cannot open Zenoh session ({_describe(opts)}): {message}")


def open_session(opts: ZenohOptions) -> zenoh.Session:
    """Open a session; the caller must close it (prefer :func:`session_scope`).

    In peer or router mode this returns within about 0.5 s even when no connect endpoint is up
    yet (Zenoh waits up to ``scouting/delay`` for the configured peers, then keeps retrying in
    the background). In client mode it waits up to ``CLIENT_CONNECT_TIMEOUT_MS`` for its link.
    """
    config = build_config(opts)
    os.environ.setdefault("ZENOH_RUNTIME", SMALL_RUNTIME)  # read when the first session opens
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        raise _open_error(e, opts) from e


@contextmanager
def session_scope(opts: ZenohOptions) -> Iterator[zenoh.Session]:
    """Open a session and close it on exit, exceptions included (see the module docstring)."""
    session = open_session(opts)
    try:
        yield session
    finally:
        close_session(session)


def answers(endpoint: str, config_file: Path | None) -> bool:
    """Whether a client session opens to ``endpoint`` (a router's) with the credentials of
    ``config_file``: the test of a ``quic/`` listener, which a TCP connect cannot make."""
    try:
        session = open_session(ZenohOptions("client", (), (endpoint,), config_file))
    except TransportError:
        return False
    close_session(session)
    return True


def close_session(session: zenoh.Session) -> None:
    """Close a session; one whose close times out is left to the process's exit.

    Zenoh's close waits for each link's send task, and a task stuck writing to a TCP socket
    whose peer is gone stays stuck until the kernel gives the connection up (tcp_retries2,
    minutes by default; seen after 30 % loss both ways on a link, tests/fleet_lab.py). By then
    the process's work is done and written: failing its exit on that would only turn a
    finished vessel into a failed one.
    """
    try:
        session.close()
    except zenoh.ZError as e:
        print(f"warning: the Zenoh session did not close in time ({_clean(e)}); exiting anyway",
              file=sys.stderr, flush=True)


def ephemeral_ports() -> tuple[int, int]:
    """The kernel's range of ports for outgoing connections (Linux; the IANA range elsewhere)."""
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 49152, 65535


def free_tcp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """`n` distinct TCP ports on `host` that were free a moment ago, outside the ephemeral range.

    Outside it on purpose: between the moment a launcher picks a vessel's port and the moment
    the vessel binds it, other processes' outgoing connections (Zenoh retrying its links) take
    ephemeral ports, and with a hundred vessels one of them would sooner or later take a port
    picked from that range (seen: "address already in use" at start and at restarts). Distinct:
    a hundred ports drawn one by one from twenty thousand collide one time in four.
    """
    lo, hi = ephemeral_ports()
    # below the range if there is room there (well clear of the well-known ports), else above
    low, high = (10000, lo) if lo > 12000 else (hi + 1, 65536)
    rng = random.SystemRandom()
    out: list[int] = []
    for _ in range(200 + 2 * n):
        if len(out) == n:
            return out
        port = rng.randrange(low, high)
        if port in out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind((host, port))
            except OSError:
                continue
        out.append(port)
    raise TransportError(f"not {n} free TCP ports on {host} outside the ephemeral range")


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """One TCP port as free_tcp_ports picks them."""
    return free_tcp_ports(1, host)[0]


def loopback_endpoint(port: int, tls: bool = False) -> str:
    """A loopback endpoint: ``tls/`` for a secure run (its config names the certificates),
    ``tcp/`` for an insecure one."""
    return f"{'tls' if tls else 'tcp'}/127.0.0.1:{port}"


def declare_state_publisher(
    session: zenoh.Session, key: str, block: bool = False
) -> zenoh.Publisher:
    """Publisher for a periodic (~100 Hz) state stream on ``key``.

    ``block=True`` is for lockstep runs, where every step's message is needed exactly once and
    flow control (not the network queue) bounds how far a vessel runs ahead.
    """
    # DROP: a state sample is superseded 10 ms later, so under congestion losing it beats
    # stalling the control loop behind a full queue. INTERACTIVE_HIGH: ahead of the default DATA
    # traffic (logs, observer dumps) on the same link, while REAL_TIME stays free for anything
    # safety-critical. express=False on purpose: on an idle link Zenoh sends a lone sample at once
    # anyway (measured ~0.1 ms loopback either way), and under back-pressure batching is what
    # keeps DROP from discarding samples. Express samples each take one of the only 2 batches of
    # the priority queue, so a short burst under CPU load already loses some.
    # BEST_EFFORT in realtime: over a quic/ link (common.network.placement) the samples travel
    # in QUIC's datagrams, which are never retransmitted, so one lost packet holds back nothing
    # after it; over tcp/ and tls/ the link itself stays reliable. Lockstep needs every sample.
    return session.declare_publisher(
        key,
        congestion_control=(
            zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        ),
        priority=zenoh.Priority.INTERACTIVE_HIGH,
        express=False,
        reliability=zenoh.Reliability.RELIABLE if block else zenoh.Reliability.BEST_EFFORT,
    )


def declare_presence_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Publisher for a vessel's presence (one sample per sensing instant, to the whole fleet).

    DROP in either clock: a lockstep consumer that lacks one says so and is sent it again
    (agents.lockstep), a realtime one senses the next. INTERACTIVE_LOW: below the state
    stream, which a vessel's law needs every step, above the default DATA traffic."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.INTERACTIVE_LOW,
        express=False,
        reliability=zenoh.Reliability.BEST_EFFORT,
    )


def declare_view_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Publisher for a view of the fleet (the ROS 2 topics): DROP, and below the fleet's own
    traffic, so that a slow viewer never holds back the observer or a vessel."""
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA_LOW
    )


def has_subscribers(publisher: zenoh.Publisher) -> bool:
    """Whether any subscriber (local or on a linked session) currently matches ``publisher``."""
    # The 1.10 stub types matching_status as bool, but it returns a MatchingStatus object, which
    # is always truthy; read .matching, and accept a plain bool should a later release fix it.
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))


def subscribe(
    session: zenoh.Session, key: str, callback: Callable[[str, bytes], None]
) -> zenoh.Subscriber[None]:
    """Call ``callback(key, payload)`` for every PUT sample matching ``key`` (wildcards allowed).

    The callback runs on a Zenoh-owned thread. The subscription lasts until ``undeclare()`` is
    called on the result or the session closes.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        # DELETE samples carry no payload, so there is no state to hand over.
        if sample.kind == zenoh.SampleKind.PUT:
            callback(str(sample.key_expr), sample.payload.to_bytes())

    return session.declare_subscriber(key, on_sample)


def subscribe_latest(
    session: zenoh.Session, key: str, capacity: int
) -> Polled:
    """A subscription the caller polls (``try_recv``) when it needs the data, keeping the newest
    ``capacity`` samples: no Python thread, no wake-up per sample, and a bounded memory whatever
    a publisher sends (older samples are overwritten)."""
    return session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))


def take_payloads(subscriber: Polled, limit: int | None = None) -> list[bytes]:
    """Every PUT payload a polled subscription holds, oldest first; at most ``limit`` samples
    taken (None: until it is empty). A ring that a flood refills while it is read empties only
    when the reader outruns Zenoh's receiving thread: ``limit`` bounds the reading, and a ring
    of ``limit`` samples (subscribe_latest) makes the ones taken the newest."""
    out = []
    n = 0
    while (limit is None or n < limit) and (sample := subscriber.try_recv()) is not None:
        n += 1
        if sample.kind == zenoh.SampleKind.PUT:
            out.append(sample.payload.to_bytes())
    return out


def declare_token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Announce this process as alive on ``key`` until the token is undeclared or the session
    closes (or the process dies: the token goes with the link)."""
    return session.liveliness().declare_token(key)


def watch_liveliness(
    session: zenoh.Session, key_expr: str, on_change: Callable[[str, bool], None]
) -> zenoh.Subscriber[None]:
    """Call ``on_change(key, True)`` when a token matching ``key_expr`` appears and
    ``on_change(key, False)`` when it goes, starting with the tokens already alive.

    Only tokens of directly linked sessions are seen (peers do not relay). Treat the calls as
    state updates, not events: a token may be reported alive more than once.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    # history=True replays the tokens that exist at declaration time; without it a watcher
    # started after its neighbours would believe them absent until they restart.
    return session.liveliness().declare_subscriber(key_expr, on_sample, history=True)


def poll_liveliness(
    session: zenoh.Session, key_expr: str
) -> Polled:
    """Like :func:`watch_liveliness`, for a caller that polls: read the changes with
    :func:`take_liveliness`."""
    return session.liveliness().declare_subscriber(
        key_expr, zenoh.handlers.FifoChannel(1024), history=True
    )


def take_liveliness(
    subscriber: Polled,
) -> list[tuple[str, bool]]:
    """The (key, alive) changes a polled liveliness subscription holds, oldest first."""
    out = []
    while (sample := subscriber.try_recv()) is not None:
        out.append((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
    return out
