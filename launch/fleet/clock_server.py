"""The coordinating launcher's clock, served to the realtime vessels of the fleet (whose side is
agents/clock_sync.py): a reply to every request, and a warning for every vessel whose clock is
further from this one than the schedule tolerates (common.network.clock.warning).

A request is stamped (t2) in the callback that takes it, as it arrives, and queued for a thread
of its own, which replies (t3) on the requesting vessel's own reply key (Zenoh's API is not to
be called from a callback): the key a request came on says whose it is, and access control lets
a vessel put only on its own (common.network.access). The thread waits on the queue, in Python,
never inside Zenoh: a thread blocked in a Zenoh receive when the interpreter finalizes aborts
the process (seen: SIGABRT, "FATAL: exception not rethrown"). ``close`` (also at the process's
exit) stops it.
"""

from __future__ import annotations

import atexit
import contextlib
import queue
import sys
import threading
import time
from collections.abc import Iterable

import zenoh

from flotilla.agents import transport
from flotilla.common.network.clock import warning
from flotilla.common.wire import keys
from flotilla.common.wire.clock import (
    ClockReply,
    ClockReport,
    decode_request,
    encode_reply,
)

QUEUE = 256  # requests waiting for a reply, one a vessel at most; the rest are dropped
WARN_AFTER = 4  # exchanges a vessel's estimate rests on before its warning is believed
CLOSE_WAIT_S = 1.0


class ClockServer:
    def __init__(self, session: zenoh.Session, fleet: str, vessels: Iterable[int],
                 dt: float) -> None:
        self.dt = dt
        self.vessels = set(vessels)
        self.reports: dict[int, ClockReport] = {}
        self.warned: dict[int, str] = {}  # the warning given, per vessel (given once)
        self.bad = 0
        self._queue: queue.Queue[tuple[float, str, bytes] | None] = queue.Queue(QUEUE)
        self._lock = threading.Lock()  # the callback's thread and the server's count and queue
        self._queued: set[int] = set()  # vessels with a request in the queue
        self._pubs = {
            v: session.declare_publisher(
                keys.clock_reply_key(fleet, v),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                express=True,
                reliability=zenoh.Reliability.BEST_EFFORT,
            )
            for v in self.vessels
        }
        self._thread = threading.Thread(target=self._serve, name="clock-server", daemon=True)
        self._thread.start()
        atexit.register(self.close)
        self._sub = transport.subscribe(session, keys.clock_key(fleet, "*"), self._on_request)

    def _on_request(self, key: str, payload: bytes) -> None:
        """Queue the request: at most one per vessel (an honest vessel awaits its reply before
        it asks again: agents.clock_sync), so that one that floods its key, or a stolen key's,
        cannot crowd the others' out of the queue."""
        t2 = time.time()
        try:
            v = keys.vessel_of(key)
        except (ValueError, IndexError):
            v = -1
        with self._lock:
            if v not in self.vessels or v in self._queued:
                self.bad += 1
                return
            self._queued.add(v)
        try:
            self._queue.put_nowait((t2, key, payload))
        except queue.Full:  # its vessel asks again
            with self._lock:
                self._queued.discard(v)
                self.bad += 1

    def close(self) -> None:
        """Stop the thread (at the latest when the process exits)."""
        atexit.unregister(self.close)
        with contextlib.suppress(queue.Full):
            self._queue.put_nowait(None)
        self._thread.join(CLOSE_WAIT_S)

    def _serve(self) -> None:
        while (item := self._queue.get()) is not None:
            t2, key, payload = item
            v = keys.vessel_of(key)  # one of self.vessels: _on_request checked it
            with self._lock:
                self._queued.discard(v)
            try:
                request = decode_request(payload)
            except ValueError:  # MessageError, or what msgpack raises
                with self._lock:
                    self.bad += 1
                continue
            pub = self._pubs[v]
            try:
                pub.put(encode_reply(ClockReply(request.nonce, t2, time.time())))
            except zenoh.ZError:
                return  # the session closed
            if request.report is not None:
                self._note(v, request.report)

    def _note(self, v: int, report: ClockReport) -> None:
        """Keep the vessel's latest report; warn of it once, when it calls for it."""
        self.reports[v] = report
        if report.exchanges < WARN_AFTER or v in self.warned:
            return
        text = warning(v, report, self.dt)
        if text is not None:
            self.warned[v] = text
            print(f"  warning: {text}", file=sys.stderr, flush=True)
