"""Hold every packet of an NFQUEUE for a fixed time, then accept it: a fixed delay for a link.

This kernel has no netem, so tests/netlab.py sends the packets it wants delayed to an NFQUEUE
(iptables ``-j NFQUEUE --queue-num N --queue-bypass``) and runs this program in the same network
namespace, usually under ``chrt -f 50``: at normal priority a 50 ms hold jitters up to 160 ms
when the machine is busy.

    python tests/delay_queue.py --queue N --delay-ms D

One thread, one FIFO: packets are appended with their arrival time as they are received (the
verdict is deferred: ``Packet.accept()`` may be called after the callback returned), and the
loop sleeps in ``select`` on the queue's socket only until the oldest packet is due, so a
release is never blocked behind a receive. Packets leave in the order they came; with one fixed
delay that is also the order in which they fall due.

Prints ``ready`` on stdout once the queue is bound (the lab installs its rule only then). On
SIGTERM or SIGINT it accepts every packet it still holds, unbinds and exits 0; should it die
instead, ``--queue-bypass`` lets the traffic flow undelayed.
"""

from __future__ import annotations

import argparse
import collections
import os
import select
import signal
import sys
import time
from typing import Any


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--queue", type=int, required=True, help="NFQUEUE number to bind")
    parser.add_argument("--delay-ms", type=float, required=True, help="hold time per packet")
    parser.add_argument("--max-len", type=int, default=4096,
                        help="packets the kernel may queue for us before it drops")
    args = parser.parse_args(argv)
    if args.delay_ms < 0:
        parser.error("--delay-ms must be >= 0")

    from netfilterqueue import COPY_META, NetfilterQueue

    delay = args.delay_ms / 1000.0
    held: collections.deque[tuple[float, Any]] = collections.deque()

    def arrived(pkt: Any) -> None:
        held.append((time.monotonic() + delay, pkt))

    # a signal only writes a byte to this pipe: select wakes up, the loop ends in order
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    stop = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    nfq = NetfilterQueue()
    # COPY_META: the payload is never read, so the kernel need not copy it to us
    nfq.bind(args.queue, arrived, max_len=args.max_len, mode=COPY_META)
    fd = nfq.get_fd()
    print("ready", flush=True)
    try:
        while not stop:
            timeout = None
            if held:
                timeout = max(0.0, held[0][0] - time.monotonic())
            readable, _, _ = select.select([fd, wake_r], [], [], timeout)
            if fd in readable:
                nfq.run(block=False)  # drains everything the socket has, never waits
            if wake_r in readable:
                os.read(wake_r, 512)
            now = time.monotonic()
            while held and held[0][0] <= now:
                held.popleft()[1].accept()
    finally:
        while held:
            held.popleft()[1].accept()
        nfq.unbind()
    return 0


if __name__ == "__main__":
    sys.exit(main())
