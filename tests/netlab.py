"""A network lab for tests: hosts as Linux network namespaces on one bridge, and real faults.

Every Flotilla vessel is its own process talking Zenoh over a network; tests that want to see
what a lossy, slow, cut or partitioned network does to it need a real network stack between the
processes, not the in-process impairments of common/link/impairments.py. ``Lab`` builds one:

* a hub namespace holding a Linux bridge, and one namespace per host whose ``eth0`` is a veth
  whose peer is a port of that bridge; addresses only inside those namespaces (a random
  ``10.X.Y.0/24``, so nothing collides with the machine's own networks or leaks to them);
* namespace names that start with ``flt<pid>x<random>-``, so two test runs on one machine never
  collide, and a Lab can tell the leftovers of a dead run (their pid is gone) from those of a
  live one;
* faults with real kernel machinery. The CI kernel has no netem (its sch_netem module is
  missing), so loss and delay cannot be netem qdiscs: random loss is made with nftables
  ``numgen random``, a fixed delay with iptables NFQUEUE and tests/delay_queue.py at real-time
  priority. Then link down/up; a tbf rate limit; a partition as nftables drops on the bridge.

Hosts' clocks can disagree too (``skew_clock``): the processes a Lab starts on a host then see
that host's wall clock, an offset from the machine's and a drift, through libfaketime preloaded
into them (the ``libfaketime`` package of the `test` extra bundles it; Debian's ``libfaketime``
does too), in their Python and in Zenoh's Rust threads alike; their monotonic clock stays the
machine's, as a host's does when NTP or a user sets its wall clock.

Every fault returns a ``Fault`` whose ``undo()`` removes it; ``close()`` undoes everything:
it ends the processes the lab started (by process group), and deletes the namespaces, which
takes the veths, the rules and the qdiscs with them. ``close()`` runs from ``__exit__``, from an
atexit hook and from a SIGTERM handler held for the Lab's lifetime, so a failing or interrupted
test still leaves nothing behind.

Netlink work (namespaces, links, addresses, link state) goes through pyroute2; nft, iptables and
tc rules are written with their own commands run inside a namespace, whose output is never
parsed.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib.util
import ipaddress
import math
import os
import re
import secrets
import selectors
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Literal

Direction = Literal["in", "out", "both"]

DELAY_QUEUE = Path(__file__).with_name("delay_queue.py")
NETNS_DIR = Path("/run/netns")
# flt<owner pid>x<random hex>-<host or "hub">
PREFIX_RE = re.compile(r"^flt(\d+)x[0-9a-f]+-")
TOOLS = ("ip", "nft", "iptables", "tc", "chrt")
# libfaketime: the `test` extra's wheel, or Debian's package
FAKETIME_IN_WHEEL = Path("vendor", "libfaketime", "src", "libfaketime.so.1")
FAKETIME_DEBIAN = (Path("/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1"),
                   Path("/usr/lib/faketime/libfaketime.so.1"))
MAX_CLOCK_OFFSET_S = 3600.0
MAX_DRIFT_PPM = 1e5
SHM = Path("/dev/shm")  # where libfaketime leaves a semaphore and a segment per process tree
CAP_NET_ADMIN = 12
CAP_SYS_ADMIN = 21  # mounting /run/netns/NAME


@dataclass(frozen=True)
class Host:
    """One host of the lab: its namespace, its address on the lab's subnet, its interface."""

    name: str
    netns: str
    address: str
    ifname: str = "eth0"


@dataclass
class Fault:
    """An active fault; ``undo()`` removes it (once; later calls do nothing)."""

    description: str
    _undo: Callable[[], None] = field(repr=False)
    done: bool = False

    def undo(self) -> None:
        if self.done:
            return
        self.done = True
        self._undo()

    # a partition reads better healed than undone
    heal = undo


@dataclass(frozen=True)
class HostClock:
    """A host's wall clock: ``offset_s`` from the machine's when a process starts, running
    ``drift_ppm`` parts per million fast (negative: slow) from there.

    libfaketime counts the drift from each process's own start, so two processes of one host
    started s seconds apart disagree by drift * s (2 ms for 1000 ppm and 2 s): the processes of
    a host that measure and step (a vessel) measure their own clock."""

    offset_s: float
    drift_ppm: float = 0.0

    def faketime(self) -> str:
        """The FAKETIME setting: "+0.050000" seconds, then " x1.001000000" with a drift.
        Plain seconds only: a unit letter (m, h, d, y) anywhere in it multiplies the offset."""
        spec = f"{self.offset_s:+.6f}"
        return spec + (f" x{1.0 + self.drift_ppm * 1e-6:.9f}" if self.drift_ppm else "")

    def env(self, library: Path) -> list[str]:
        """``env`` and its assignments, to put before a command: only that command (not
        ``ip netns exec`` before it) is preloaded. DONT_FAKE_MONOTONIC: a faked monotonic clock
        jumps to the wall clock's value, and Python's time.sleep, which sleeps to a monotonic
        deadline, then never wakes. NO_FAKE_STAT: faking files' times takes a semaphore that the
        host's processes share, at every stat() (every import), and Flotilla reads no file
        times."""
        return ["env", f"LD_PRELOAD={library}", f"FAKETIME={self.faketime()}",
                "DONT_FAKE_MONOTONIC=1", "FAKETIME_DONT_FAKE_MONOTONIC=1", "NO_FAKE_STAT=1"]


def faketime_library() -> Path | None:
    """libfaketime's shared library: the `libfaketime` wheel's (the `test` extra), else
    Debian's; None where neither is installed. The wheel's package is found without importing
    it (its module needs python-dateutil; only its library is used)."""
    spec = importlib.util.find_spec("libfaketime")
    for where in (spec.submodule_search_locations or []) if spec else []:
        lib = Path(where) / FAKETIME_IN_WHEEL
        if lib.is_file():
            return lib
    return next((p for p in FAKETIME_DEBIAN if p.is_file()), None)


def clock_unavailable_reason() -> str | None:
    """Why hosts' clocks cannot be skewed here (no libfaketime), or None."""
    if faketime_library() is None:
        return ("no libfaketime: pip install -e '.[test]' (the libfaketime wheel), or "
                "apt-get install libfaketime")
    return None


def _capabilities() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("CapEff:"):
            return int(line.split()[1], 16)
    return 0


def unavailable_reason() -> str | None:
    """Why a Lab cannot be made on this machine, or None when it can.

    Checked: CAP_NET_ADMIN and CAP_SYS_ADMIN (root has both; namespaces need the first to be
    configured and the second to be named under /run/netns), the commands ip, nft, iptables,
    tc and chrt, and the Python packages pyroute2 (the `test` extra) and netfilterqueue (the
    `netlab` extra, which builds against Debian's libnetfilter-queue-dev: .ci/run installs it).
    """
    caps = _capabilities()
    missing_caps = [name for bit, name in ((CAP_NET_ADMIN, "CAP_NET_ADMIN"),
                                           (CAP_SYS_ADMIN, "CAP_SYS_ADMIN"))
                    if not caps >> bit & 1]
    if missing_caps:
        return (f"network namespaces need CAP_NET_ADMIN and CAP_SYS_ADMIN, as root has them; "
                f"{' and '.join(missing_caps)} missing (euid {os.geteuid()})")
    tools = [t for t in TOOLS if shutil.which(t) is None]
    if tools:
        return (f"missing commands {', '.join(tools)}: apt-get install iproute2 nftables "
                f"iptables util-linux")
    for module in ("pyroute2", "netfilterqueue"):
        try:
            __import__(module)
        except ImportError as e:
            return (f"Python package {module} missing ({e}): pip install -e '.[test]' "
                    f"(netfilterqueue needs Debian's libnetfilter-queue-dev to build)")
    return None


def lab_or_skip(hosts: int | list[str], subnet: str | None = None) -> Lab:
    """A Lab, or pytest.skip with the precise reason where namespaces truly cannot be made.

    Only the checks of ``unavailable_reason`` lead to a skip: where they pass (CI runs as root
    with the tools installed), a Lab that then fails to build is an error, not a skip.
    """
    import pytest

    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(f"netlab: {reason}")
    return Lab(hosts, subnet)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_dead_leftovers() -> list[str]:
    """Delete namespaces of earlier Labs whose owner process is gone; returns their names.

    Only names of the Lab pattern ``flt<pid>x<hex>-...`` whose pid is not alive are touched;
    anything else (another engineer's namespaces, a live Lab's) is left alone.
    """
    from pyroute2 import netns

    removed = []
    for name in netns.listnetns():
        m = PREFIX_RE.match(name)
        if m and not _pid_alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                netns.remove(name)
                removed.append(name)
    return removed


def interface_index(ipr: Any, ifname: str) -> int:
    """The interface's index, from a dump: pyroute2 0.9's link_lookup(ifname=...) failed with
    ENODEV on a fresh socket into another namespace, a dump does not."""
    for link in ipr.get_links():
        if link.get("IFLA_IFNAME") == ifname:
            return int(link["index"])
    raise LookupError(f"no interface {ifname}")


def _random_subnet() -> ipaddress.IPv4Network:
    return ipaddress.IPv4Network(f"10.{secrets.randbelow(254) + 1}.{secrets.randbelow(256)}.0/24")


class Lab:
    """Hosts as network namespaces on one bridge; faults on their links. A context manager.

    ``hosts`` is a count (hosts named h0, h1, ...) or a list of names. ``subnet`` defaults to a
    random 10.X.Y.0/24; host i gets address i+1.
    """

    def __init__(self, hosts: int | list[str], subnet: str | None = None) -> None:
        from pyroute2 import IPRoute, netns

        names = [f"h{i}" for i in range(hosts)] if isinstance(hosts, int) else list(hosts)
        if not names or len(set(names)) != len(names):
            raise ValueError(f"hosts must be distinct and at least one: {names}")
        net = ipaddress.IPv4Network(subnet) if subnet else _random_subnet()
        if len(names) > net.num_addresses - 2:
            raise ValueError(f"{len(names)} hosts do not fit in {net}")
        self.subnet = net
        self._owner = os.getpid()
        self.prefix = f"flt{self._owner}x{secrets.token_hex(3)}-"
        self.hub = self.prefix + "hub"
        self.hosts: dict[str, Host] = {}
        self.removed_leftovers = remove_dead_leftovers()
        self._procs: list[subprocess.Popen[Any]] = []
        self._faults: list[Fault] = []
        self._namespaces: list[str] = []
        self._queue_nums: dict[str, int] = {}
        self._clocks: dict[str, HostClock] = {}
        self._clocked: list[int] = []  # pids of the processes started with a host's clock
        self._table_seq = 0
        self._closed = False
        self._lock = threading.RLock()
        self._prev_sigterm: Any = None
        self._handler_installed = False
        atexit.register(self.close)
        if threading.current_thread() is threading.main_thread():
            self._prev_sigterm = signal.signal(signal.SIGTERM, self._on_sigterm)
            self._handler_installed = True
        try:
            netns.create(self.hub)
            self._namespaces.append(self.hub)
            with IPRoute(netns=self.hub) as hub:
                hub.link("add", ifname="br0", kind="bridge")
                bridge = interface_index(hub, "br0")
                for i, name in enumerate(names):
                    ns = self.prefix + name
                    netns.create(ns)
                    self._namespaces.append(ns)
                    port = f"p{i}"
                    hub.link("add", ifname=port, kind="veth",
                             peer={"ifname": "eth0", "net_ns_fd": ns})
                    idx = interface_index(hub, port)
                    hub.link("set", index=idx, master=bridge, state="up")
                    address = str(net.network_address + i + 1)
                    with IPRoute(netns=ns) as ipr:
                        lo = interface_index(ipr, "lo")
                        ipr.link("set", index=lo, state="up")
                        eth = interface_index(ipr, "eth0")
                        ipr.addr("add", index=eth, address=address, prefixlen=net.prefixlen)
                        ipr.link("set", index=eth, state="up")
                    self.hosts[name] = Host(name, ns, address)
                lo = interface_index(hub, "lo")
                hub.link("set", index=lo, state="up")
                hub.link("set", index=bridge, state="up")
            self._ports = {name: f"p{i}" for i, name in enumerate(names)}
        except BaseException:
            self.close()
            raise

    # --- life cycle -----------------------------------------------------------------------

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_sigterm(self, signum: int, frame: FrameType | None) -> None:
        if os.getpid() != self._owner:
            return
        prev = self._prev_sigterm
        self.close()  # restores the previous handler
        if callable(prev):
            prev(signum, frame)
        elif prev == signal.SIG_DFL:
            os.kill(os.getpid(), signal.SIGTERM)  # die of it, as we would have without the lab

    def close(self) -> None:
        """End the lab's processes by process group, undo faults, delete the namespaces.

        Idempotent, and safe from a signal handler or atexit. The hub goes last, so that no
        host's veth is ever left without its bridge while the host still exists.
        """
        if os.getpid() != self._owner:
            # a forked child (pyroute2 forks one to open a socket in another namespace) inherits
            # the atexit hook: only the process that made the lab may tear it down
            return
        with self._lock:
            if self._closed:
                return
            self._closed = True
        # a SIGTERM or Ctrl-C now would stop the cleanup halfway: hold them until it is done
        # (then SIGTERM meets the previous handler again, and does what it would have done)
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
        try:
            self._teardown()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)

    def _teardown(self) -> None:
        self._stop_processes(self._procs)
        self._remove_faketime_leftovers()
        for fault in self._faults:
            # nothing to run: its rules and qdiscs go with the namespace, its processes went above
            fault.done = True
        from pyroute2 import netns

        for ns in sorted(self._namespaces, key=lambda n: n == self.hub):
            with contextlib.suppress(OSError):
                netns.remove(ns)
        if self._handler_installed:
            self._handler_installed = False
            if signal.getsignal(signal.SIGTERM) == self._on_sigterm:
                signal.signal(signal.SIGTERM, self._prev_sigterm)
        atexit.unregister(self.close)

    @staticmethod
    def _stop_processes(procs: Sequence[subprocess.Popen[Any]], grace: float = 3.0) -> None:
        """SIGTERM each process group, wait up to ``grace`` s, SIGKILL what is left."""
        groups = []
        for p in procs:
            # the group exists while any member lives, so its id cannot have been reused
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
                groups.append(p)
        deadline = time.monotonic() + grace
        for p in groups:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, deadline - time.monotonic()))
        for p in groups:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)

    # --- processes ------------------------------------------------------------------------

    def _host(self, host: str) -> Host:
        try:
            return self.hosts[host]
        except KeyError:
            raise KeyError(f"no host {host!r} in this lab (hosts: {list(self.hosts)})") from None

    def _in(self, ns: str, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", ns, *argv]

    def _clocked_argv(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` under the host's clock (skew_clock), if it has one."""
        clock = self._clocks.get(host)
        if clock is None:
            return list(argv)
        library = faketime_library()
        assert library is not None  # skew_clock checked
        return [*clock.env(library), *argv]

    def popen(self, host: str, argv: list[str], *, clock: bool = True,
              **kw: Any) -> subprocess.Popen[Any]:
        """Start ``argv`` inside the host's namespace, in a process group of its own; on the
        host's clock (skew_clock) unless ``clock`` is False.

        The lab remembers it: ``close()`` ends its whole group (SIGTERM, a grace, SIGKILL), so
        children it forks go too, and nothing outside the group is ever signalled.
        """
        if self._closed:
            raise RuntimeError("lab is closed")
        kw.setdefault("start_new_session", True)
        if not kw["start_new_session"]:
            raise ValueError("lab processes need their own session (start_new_session=True)")
        command = self._clocked_argv(host, argv) if clock else list(argv)
        p = subprocess.Popen(self._in(self._host(host).netns, command), **kw)
        self._procs.append(p)
        if command != argv:
            self._clocked.append(p.pid)  # ip netns exec and env exec: the pid is the program's
        return p

    def run(self, host: str, argv: list[str], check: bool = True,
            input: str | None = None, timeout: float = 30) -> subprocess.CompletedProcess[str]:
        """Run ``argv`` to its end inside the host's namespace, on the host's clock
        (skew_clock); output captured as text."""
        return self._run_ns(self._host(host).netns, self._clocked_argv(host, argv), check, input,
                            timeout)

    @staticmethod
    def _run_ns(ns: str, argv: Sequence[str], check: bool = True, input: str | None = None,
                timeout: float = 30) -> subprocess.CompletedProcess[str]:
        r = subprocess.run(["ip", "netns", "exec", ns, *argv], input=input, text=True,
                           capture_output=True, timeout=timeout)
        if check and r.returncode != 0:
            raise subprocess.CalledProcessError(r.returncode, r.args, r.stdout,
                                                f"{r.stderr}\n(in {ns}: {' '.join(argv)})")
        return r

    def _add(self, description: str, undo: Callable[[], None]) -> Fault:
        fault = Fault(description, undo)
        self._faults.append(fault)
        return fault

    def _nft_table(self, ns: str, family: str, chains: dict[str, tuple[str, list[str]]]) -> Fault:
        """One nft table of its own per fault, so undoing it is deleting that table.

        ``chains`` maps a chain name to its hook (e.g. 'forward', 'ingress device "eth0"') and
        its rules.
        """
        self._table_seq += 1
        table = f"flt{self._table_seq}"
        body = "\n".join(
            f"  chain {name} {{\n    type filter hook {hook} priority 0; policy accept;\n"
            + "".join(f"    {rule}\n" for rule in rules) + "  }"
            for name, (hook, rules) in chains.items())
        self._run_ns(ns, ["nft", "-f", "-"], input=f"table {family} {table} {{\n{body}\n}}\n")

        def undo() -> None:
            self._run_ns(ns, ["nft", "delete", "table", family, table], check=False)

        return self._add(f"nft {family} {table} in {ns}", undo)

    @staticmethod
    def _directions(direction: Direction) -> list[Literal["in", "out"]]:
        if direction not in ("in", "out", "both"):
            raise ValueError(f"direction must be in, out or both, not {direction!r}")
        return ["in", "out"] if direction == "both" else [direction]

    # --- faults ---------------------------------------------------------------------------

    def loss(self, host: str, percent: float, direction: Direction = "in",
             peer: str | None = None) -> Fault:
        """Drop ``percent`` % of the host's IPv4 packets at random (nftables numgen random).

        The drop is on the wire: on the hub's bridge (bridge family, forward hook), as the
        packets leave the host's port ("out") or enter it towards the host ("in"). Not in the
        host itself: a drop on its own output path (the output hook, or even its eth0's netdev
        egress hook) is reported back to the sender at once, TCP then re-sends the segment
        within microseconds, and the loss costs nothing (measured: 30 % "out" there, 5
        retransmissions in 933 segments). ``direction`` is the host's: "in" drops what it
        receives, "out" what it sends, "both" each independently. With ``peer`` only the
        packets between the host and that peer are affected. Resolution 0.01 %.
        """
        if not 0 <= percent <= 100:
            raise ValueError(f"percent must be within 0..100, not {percent}")
        h = self._host(host)
        port = self._ports[host]
        threshold = round(percent * 100)
        rules = []
        for way in self._directions(direction):
            match = f'{"oifname" if way == "in" else "iifname"} "{port}" meta protocol ip '
            if peer is not None:
                match += f"ip {'saddr' if way == 'in' else 'daddr'} {self._host(peer).address} "
            rules.append(f"{match}numgen random mod 10000 < {threshold} drop")
        fault = self._nft_table(self.hub, "bridge", {"forward": ("forward", rules)})
        fault.description = f"loss {percent}% {direction} at {h.name}" + (
            f" from/to {peer}" if peer else "")
        return fault

    def delay(self, host: str, ms: float, direction: Direction = "in", peer: str | None = None,
              protocol: str | None = None, realtime: bool = True) -> Fault:
        """Hold the host's IPv4 packets ``ms`` milliseconds (iptables NFQUEUE, delay_queue.py).

        Each call starts its own tests/delay_queue.py inside the host's namespace under
        ``chrt -f 50`` (a 50 ms hold jitters up to 160 ms at normal priority on a busy machine)
        and only then adds the rule, with ``--queue-bypass`` so that traffic flows undelayed
        should the program die. ``protocol`` (e.g. "tcp", "udp") limits it to one protocol;
        ``peer`` to the packets between host and peer. "both" delays each way (twice ``ms``
        on a round trip). Packets keep their order. ``realtime=False`` runs the program at
        normal priority (for comparison); so does a machine where chrt is refused.
        """
        if ms < 0:
            raise ValueError(f"ms must be >= 0, not {ms}")
        h = self._host(host)
        ways = self._directions(direction)
        queue = self._queue_nums.get(host, 0)
        self._queue_nums[host] = queue + 1
        argv = [sys.executable, str(DELAY_QUEUE), "--queue", str(queue), "--delay-ms", str(ms)]
        realtime = realtime and subprocess.run(["chrt", "-f", "50", "true"],
                                               capture_output=True).returncode == 0
        if realtime:
            argv = ["chrt", "-f", "50", *argv]
        # the network's machinery, not the host's: on the machine's clock
        proc = self.popen(host, argv, clock=False, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
        self._await_ready(proc, f"delay_queue in {h.netns}")
        rules = []
        for way in ways:
            chain = "INPUT" if way == "in" else "OUTPUT"
            spec = []
            if protocol:
                spec += ["-p", protocol]
            if peer is not None:
                spec += ["-s" if way == "in" else "-d", self._host(peer).address]
            spec += ["-j", "NFQUEUE", "--queue-num", str(queue), "--queue-bypass"]
            self._run_ns(h.netns, ["iptables", "-I", chain, *spec])
            rules.append((chain, spec))

        def undo() -> None:
            for chain, spec in rules:
                self._run_ns(h.netns, ["iptables", "-D", chain, *spec], check=False)
            self._stop_processes([proc])

        what = f"delay {ms} ms {direction} at {host}" + (f" from/to {peer}" if peer else "")
        return self._add(what + ("" if realtime else " (not real-time)"), undo)

    @staticmethod
    def _await_ready(proc: subprocess.Popen[str], what: str, timeout: float = 10) -> None:
        assert proc.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            if sel.select(timeout) and proc.stdout.readline().strip() == "ready":
                return
        proc.kill()
        _, err = proc.communicate(timeout=5)
        raise RuntimeError(f"{what} did not start (exit {proc.returncode}): {err.strip()}")

    def _set_port(self, host: str, state: str) -> None:
        from pyroute2 import IPRoute

        self._host(host)
        with IPRoute(netns=self.hub) as hub:
            hub.link("set", index=interface_index(hub, self._ports[host]), state=state)

    def link_down(self, host: str) -> Fault:
        """Cut the host's cable: its bridge port goes down (the host sees NO-CARRIER).

        The port rather than the host's own eth0, so that the host keeps its addresses and
        routes, as a host whose cable is pulled does; what it sends is lost. ``undo()`` is
        ``link_up``.
        """
        self._set_port(host, "down")
        return self._add(f"link down at {host}", lambda: self._set_port(host, "up"))

    def link_up(self, host: str) -> None:
        """Put the host's bridge port back up (and forget the link_down faults of that host)."""
        for fault in self._faults:
            if fault.description == f"link down at {host}":
                fault.done = True
        self._set_port(host, "up")

    def rate_limit(self, host: str, kbit: float, burst_bytes: int = 4096,
                   latency_ms: float = 50) -> Fault:
        """Cap what the host *sends* to ``kbit`` kbit/s: a tbf as the root qdisc of its eth0.

        ``burst_bytes`` is the bucket (at least one full frame, 1514 bytes), ``latency_ms``
        how long a packet may wait for tokens before tbf drops it. Ingress is not shaped at all
        (tbf only queues egress): to cap what a host receives, rate-limit its peers, or shape
        its bridge port in the hub, which is the hub's egress towards the host.
        """
        h = self._host(host)
        self._run_ns(h.netns, ["tc", "qdisc", "replace", "dev", h.ifname, "root", "tbf",
                               "rate", f"{kbit}kbit", "burst", str(burst_bytes),
                               "latency", f"{latency_ms}ms"])

        def undo() -> None:
            self._run_ns(h.netns, ["tc", "qdisc", "del", "dev", h.ifname, "root"], check=False)

        return self._add(f"rate {kbit} kbit/s out of {host}", undo)

    def partition(self, group_a: list[str], group_b: list[str]) -> Fault:
        """Drop everything between the two groups, both ways, on the bridge; ``heal()`` it.

        The drop is on the hub's bridge (nftables bridge family, forward hook), like a switch
        configured to separate them: the hosts themselves keep their rules untouched, and hosts
        within a group still reach each other.
        """
        if set(group_a) & set(group_b):
            raise ValueError(f"groups overlap: {set(group_a) & set(group_b)}")
        a = ", ".join(self._host(x).address for x in group_a)
        b = ", ".join(self._host(x).address for x in group_b)
        rules = [f"ip saddr {{ {a} }} ip daddr {{ {b} }} drop",
                 f"ip saddr {{ {b} }} ip daddr {{ {a} }} drop"]
        fault = self._nft_table(self.hub, "bridge", {"forward": ("forward", rules)})
        fault.description = f"partition {group_a} | {group_b}"
        return fault

    def skew_clock(self, host: str, offset_s: float, drift_ppm: float = 0.0) -> Fault:
        """The host's wall clock ``offset_s`` from the machine's, and ``drift_ppm`` fast from
        there (HostClock), for every process started on it from now on (popen, run; not the
        delay queues, which are the network's). ``undo()``: the processes started afterwards
        are on the machine's clock again; those running keep theirs.

        Raises ValueError for an offset beyond MAX_CLOCK_OFFSET_S or a drift beyond
        MAX_DRIFT_PPM (or not finite), RuntimeError where there is no libfaketime
        (clock_unavailable_reason)."""
        self._host(host)
        if not (math.isfinite(offset_s) and abs(offset_s) <= MAX_CLOCK_OFFSET_S):
            raise ValueError(f"offset_s must be within +-{MAX_CLOCK_OFFSET_S:g} s, not {offset_s}")
        if not (math.isfinite(drift_ppm) and abs(drift_ppm) <= MAX_DRIFT_PPM):
            raise ValueError(f"drift_ppm must be within +-{MAX_DRIFT_PPM:g}, not {drift_ppm}")
        reason = clock_unavailable_reason()
        if reason is not None:
            raise RuntimeError(reason)
        clock = HostClock(offset_s, drift_ppm)
        self._clocks[host] = clock

        def undo() -> None:
            if self._clocks.get(host) == clock:
                del self._clocks[host]

        drift = f", drift {drift_ppm:+g} ppm" if drift_ppm else ""
        return self._add(f"clock {offset_s * 1e3:+g} ms{drift} at {host}", undo)

    def _remove_faketime_leftovers(self) -> None:
        """libfaketime's semaphore and segment of each process tree started on a host's clock
        (the first process makes them and its children share them; one killed leaves them)."""
        for pid in self._clocked:
            for name in (f"faketime_shm_{pid}", f"sem.faketime_sem_{pid}"):
                with contextlib.suppress(OSError):
                    (SHM / name).unlink()

    # --- introspection --------------------------------------------------------------------

    def namespaces(self) -> list[str]:
        """The lab's namespaces that exist now (empty after close())."""
        return namespaces_with_prefix(self.prefix)

    def pids(self) -> list[int]:
        """PIDs of the processes the lab started (alive or not)."""
        return [p.pid for p in self._procs]

    def faults(self) -> Iterator[Fault]:
        """The faults still active."""
        return (f for f in self._faults if not f.done)


def namespaces_with_prefix(prefix: str) -> list[str]:
    from pyroute2 import netns

    return [n for n in netns.listnetns() if n.startswith(prefix)]
