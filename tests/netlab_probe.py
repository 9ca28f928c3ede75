"""Tiny traffic programs that tests/test_netlab.py runs inside lab namespaces.

    python tests/netlab_probe.py udp-echo PORT
    python tests/netlab_probe.py tcp-echo PORT
    python tests/netlab_probe.py udp-probe ADDR PORT COUNT INTERVAL_S     -> JSON on stdout
    python tests/netlab_probe.py tcp-probe ADDR PORT COUNT INTERVAL_S     -> JSON on stdout
    python tests/netlab_probe.py tcp-sink PORT                            -> JSON per connection
    python tests/netlab_probe.py tcp-send ADDR PORT SECONDS

The probes send COUNT numbered messages, INTERVAL_S apart, and report which came back and each
one's round trip in ms: {"sent": n, "received": k, "rtt_ms": [...]}. The UDP one does not wait
for a reply before the next datagram, so a lost datagram costs no time. Every loop is bounded.
"""

from __future__ import annotations

import contextlib
import json
import select
import socket
import struct
import sys
import time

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
    else:
        raise SystemExit(f"unknown command {cmd}")


if __name__ == "__main__":
    main(sys.argv[1:])
