"""Tiny traffic programs that tests/test_netlab.py runs inside lab namespaces.

    python tests/netlab_probe.py udp-echo PORT
    python tests/netlab_probe.py tcp-echo PORT
    python tests/netlab_probe.py udp-probe ADDR PORT COUNT INTERVAL_S     -> JSON on stdout
    python tests/netlab_probe.py tcp-probe ADDR PORT COUNT INTERVAL_S     -> JSON on stdout
    python tests/netlab_probe.py tcp-sink PORT                            -> JSON per connection
    python tests/netlab_probe.py tcp-send ADDR PORT SECONDS
    python tests/netlab_probe.py clock SECONDS                            -> JSON on stdout

The probes send COUNT numbered messages, INTERVAL_S apart, and report which came back and each
one's round trip in ms: {"sent": n, "received": k, "rtt_ms": [...]}. The UDP one does not wait
for a reply before the next datagram, so a lost datagram costs no time. Every loop is bounded.

The clock probe compares, at its start and again SECONDS later, what the process's clocks say
with the kernel's, read by the system call itself (past any preloaded library): Python's wall
clock (in the main thread and another), its monotonic clock, and a Zenoh timestamp (made by
Zenoh's Rust code); and how long a 50 ms time.sleep takes on the kernel's monotonic clock:
{"at_start": {...}, "later": {...}} in ms, the differences process minus kernel.
"""

from __future__ import annotations

import contextlib
import json
import select
import socket
import struct
import sys
import time
from collections.abc import Callable
from typing import Any

SEQ = struct.Struct("!I")


def udp_echo(port: int) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("0.0.0.0", port))
    while True:
        data, addr = s.recvfrom(2048)
        with contextlib.suppress(OSError):  # EPERM from a firewall rule: a lost reply
            s.sendto(data, addr)


def tcp_echo(port: int) -> None:
    import socketserver

    class Echo(socketserver.StreamRequestHandler):
        def handle(self) -> None:
            while data := self.request.recv(4096):
                self.request.sendall(data)

    socketserver.ThreadingTCPServer.allow_reuse_address = True
    socketserver.ThreadingTCPServer.daemon_threads = True
    with socketserver.ThreadingTCPServer(("0.0.0.0", port), Echo) as server:
        server.serve_forever()


def udp_probe(addr: str, port: int, count: int, interval: float) -> dict[str, object]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent: dict[int, float] = {}
    rtts: dict[int, float] = {}
    start = time.monotonic()
    end = start + count * interval + 1.0  # replies may come up to 1 s after the last send
    seq = 0
    while True:
        now = time.monotonic()
        if seq < count and now >= start + seq * interval:
            sent[seq] = now
            with contextlib.suppress(OSError):  # unreachable now: that datagram is lost
                s.sendto(SEQ.pack(seq), (addr, port))
            seq += 1
            continue
        if now >= end or (seq == count and len(rtts) == count):
            break
        wake = start + seq * interval if seq < count else end
        readable, _, _ = select.select([s], [], [], max(0.0, min(wake, end) - now))
        if readable:
            data, _ = s.recvfrom(64)
            n = SEQ.unpack(data[:4])[0]
            if n in sent and n not in rtts:
                rtts[n] = (time.monotonic() - sent[n]) * 1000
    return {"sent": count, "received": len(rtts), "rtt_ms": [rtts[k] for k in sorted(rtts)]}


def tcp_probe(addr: str, port: int, count: int, interval: float) -> dict[str, object]:
    s = socket.create_connection((addr, port), timeout=5)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    rtts = []
    for seq in range(count):
        t = time.monotonic()
        s.sendall(SEQ.pack(seq))
        got = b""
        while len(got) < SEQ.size:
            chunk = s.recv(SEQ.size - len(got))
            if not chunk:
                raise ConnectionError("echo server closed")
            got += chunk
        rtts.append((time.monotonic() - t) * 1000)
        time.sleep(interval)
    return {"sent": count, "received": len(rtts), "rtt_ms": rtts}


def tcp_sink(port: int) -> None:
    srv = socket.create_server(("0.0.0.0", port), reuse_port=True)
    while True:
        conn, _ = srv.accept()
        total, first, last = 0, 0.0, 0.0
        while data := conn.recv(65536):
            now = time.monotonic()
            if not total:
                first = now
            total += len(data)
            last = now
        conn.close()
        print(json.dumps({"bytes": total, "seconds": last - first}), flush=True)


def tcp_send(addr: str, port: int, seconds: float) -> None:
    s = socket.create_connection((addr, port), timeout=10)
    block = b"x" * 16384
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s.sendall(block)
    s.close()


_CLOCK_GETTIME = {"x86_64": 228, "aarch64": 113}  # the system call's number
_REALTIME, _MONOTONIC = 0, 1


def _kernel_clock_reader() -> Callable[[int], float]:
    """A reader of the kernel's clocks by the system call itself, made once (loading ctypes
    takes milliseconds, which must not fall between two readings)."""
    import ctypes
    import platform

    class Timespec(ctypes.Structure):
        _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]

    syscall = ctypes.CDLL(None, use_errno=True).syscall
    number = _CLOCK_GETTIME[platform.machine()]
    ts = Timespec()

    def read(clock_id: int) -> float:
        if syscall(number, clock_id, ctypes.byref(ts)) != 0:
            raise OSError(ctypes.get_errno(), "clock_gettime")
        return ts.tv_sec + ts.tv_nsec * 1e-9

    return read


def _minus_kernel(read: Callable[[int], float], clock_id: int, f: Callable[[], float]) -> float:
    """f() minus the kernel's clock, read just before and just after it (ms): of 20 tries the
    one read closest together (another thread taking the GIL between two readings would make
    the bracket, and the error, milliseconds wide)."""
    best = (float("inf"), 0.0)
    for _ in range(20):
        before = read(clock_id)
        x = f()
        after = read(clock_id)
        best = min(best, (after - before, x - (before + after) / 2.0))
    return best[1] * 1e3


def _clocks_now(read: Callable[[int], float], session: Any) -> dict[str, float]:
    import threading

    in_thread: list[float] = []
    t = threading.Thread(target=lambda: in_thread.append(
        _minus_kernel(read, _REALTIME, time.time)))
    t.start()
    t.join()
    before = read(_MONOTONIC)
    time.sleep(0.05)
    slept = read(_MONOTONIC) - before
    return {
        "wall_ms": _minus_kernel(read, _REALTIME, time.time),
        "thread_wall_ms": in_thread[0],
        "monotonic_ms": _minus_kernel(read, _MONOTONIC, time.monotonic),
        "zenoh_ms": _minus_kernel(read, _REALTIME,
                                  lambda: session.new_timestamp().get_time().timestamp()),
        "sleep_50_ms": slept * 1e3,
    }


def clock(seconds: float) -> dict[str, dict[str, float]]:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    with zenoh.open(config) as session:
        read = _kernel_clock_reader()
        first = _clocks_now(read, session)
        time.sleep(min(max(seconds, 0.0), 60.0))
        return {"at_start": first, "later": _clocks_now(read, session)}


def main(argv: list[str]) -> None:
    cmd, *a = argv
    if cmd == "udp-echo":
        udp_echo(int(a[0]))
    elif cmd == "tcp-echo":
        tcp_echo(int(a[0]))
    elif cmd in ("udp-probe", "tcp-probe"):
        probe = udp_probe if cmd == "udp-probe" else tcp_probe
        print(json.dumps(probe(a[0], int(a[1]), int(a[2]), float(a[3]))))
    elif cmd == "tcp-sink":
        tcp_sink(int(a[0]))
    elif cmd == "tcp-send":
        tcp_send(a[0], int(a[1]), float(a[2]))
    elif cmd == "clock":
        print(json.dumps(clock(float(a[0]))))
    else:
        raise SystemExit(f"unknown command {cmd}")


if __name__ == "__main__":
    main(sys.argv[1:])
