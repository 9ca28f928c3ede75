"""A realtime vessel's clock against the coordinator's: the requests, the replies, the time base
(the exchange and the estimate are pure: common.network.clock; their wire form:
common.wire.clock).

A thread of its own sends a request every FAST_EVERY_S until the vessel's first step, then
every EVERY_S, and never while one is awaited (for up to MAX_ROUND_TRIP_S): on a thin link
the exchanges slow down to its round trip instead of filling it (at 20 a second, four
vessels' exchanges were more than a 64 kbit/s link to the coordinator carries, and the fleet
did not start). A reply is stamped (t4) in the callback that takes it, as it arrives, and
counts only if its nonce is that of a request still awaited (each once, for
MAX_ROUND_TRIP_S). The
main loop reads the fleet's clock, its own plus the correction (``fleet``, ``now``): the
correction then follows the latest estimate (common.network.clock.TimeBase). A vessel that never
hears the coordinator (no launcher serves it: started by hand with --start-at) steps on its own
clock, as before this existed, and says so in its stats.
"""

from __future__ import annotations

import atexit
import math
import secrets
import threading
import time
from typing import Any

import zenoh

from flotilla.agents import transport
from flotilla.common.network.clock import (
    MAX_ROUND_TRIP_S,
    Estimate,
    Exchange,
    TimeBase,
    estimate,
    exchange_problem,
)
from flotilla.common.wire import keys
from flotilla.common.wire.clock import (
    MAX_NONCE,
    ClockReport,
    ClockRequest,
    decode_reply,
    encode_request,
)
from flotilla.common.wire.messages import MessageError

FAST_EVERY_S = 0.05  # between two requests before the first step: an estimate by the start
EVERY_S = 1.0  # ... after it: the drift, and a coordinator's clock that is stepped meanwhile
WAIT_S = 3.0  # how long a vessel waits for a first estimate before it says it is ready
HISTORY = 64  # exchanges kept (common.network.clock.estimate reads the newest KEEP)
CLOSE_WAIT_S = 1.0


class FleetClock:
    """The coordinator's clock as this vessel knows it (see the module docstring)."""

    def __init__(self, session: zenoh.Session, fleet: str, vessel: int,
                 correct: bool = True) -> None:
        self.base = TimeBase(correct)
        self._lock = threading.Lock()
        self._pending: dict[int, float] = {}  # nonce -> t1
        self._exchanges: list[Exchange] = []
        self._estimate: Estimate | None = None
        self._asked_at: float | None = None  # monotonic: when ready() was first asked
        self.stepping = False  # the vessel's first step is done: requests slow down
        self.bad_replies = 0
        self.first_reply_s: float | None = None  # after the first request (monotonic)
        self._stop = threading.Event()
        self._answered = threading.Event()  # no request awaited
        self._answered.set()
        self._started = time.monotonic()
        self._pub = session.declare_publisher(
            keys.clock_key(fleet, vessel),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,  # a request waiting in a batch would only widen the round trip
            reliability=zenoh.Reliability.BEST_EFFORT,  # one retransmitted is one filtered out
        )
        self._sub = transport.subscribe(session, keys.clock_reply_key(fleet, vessel),
                                        self._on_reply)
        self._thread = threading.Thread(target=self._requests, name="clock", daemon=True)
        self._thread.start()
        # stopped before the interpreter finalizes: a thread inside Zenoh then aborts the
        # process (launch/fleet/clock_server.py)
        atexit.register(self.close)

    # -- the thread and the callback -------------------------------------------------------

    def _requests(self) -> None:
        while not self._stop.wait(EVERY_S if self.stepping else FAST_EVERY_S):
            self._answered.wait(MAX_ROUND_TRIP_S)
            self._answered.clear()
            if self._stop.is_set():
                return
            nonce = secrets.randbelow(MAX_NONCE + 1)
            with self._lock:
                report = self._report()
                now = time.time()
                # an unanswered request is forgotten once no reply could count any more
                self._pending = {n: t for n, t in self._pending.items()
                                 if now - t <= MAX_ROUND_TRIP_S}
                t1 = time.time()
                self._pending[nonce] = t1
            try:
                self._pub.put(encode_request(ClockRequest(nonce, t1, report)))
            except zenoh.ZError:
                return  # the session closed: the process is ending

    def _on_reply(self, _key: str, payload: bytes) -> None:
        t4 = time.time()
        try:
            reply = decode_reply(payload)
        except MessageError:
            self.bad_replies += 1
            return
        with self._lock:
            t1 = self._pending.pop(reply.nonce, None)
            if t1 is None:  # not awaited: a replay, a duplicate, or too late
                self.bad_replies += 1
                return
            e = Exchange(t1, reply.t2, reply.t3, t4)
            if exchange_problem(e) is not None:
                self.bad_replies += 1
                return
            self._answered.set()
            if self.first_reply_s is None:
                self.first_reply_s = time.monotonic() - self._started
            self._exchanges = [*self._exchanges[-(HISTORY - 1):], e]
            self._estimate = estimate(self._exchanges)

    def _report(self) -> ClockReport | None:
        est = self._estimate
        if est is None:
            return None
        return ClockReport(est.offset_at(time.time()), est.uncertainty, est.drift,
                           self.base.correction, len(self._exchanges))

    # -- the main loop's side --------------------------------------------------------------

    def ready(self) -> bool:
        """Whether the vessel may say it is ready: it has an estimate, or has waited WAIT_S
        for one since first asked (then it steps on its own clock until one comes)."""
        if self._estimate is not None:
            return True
        now = time.monotonic()
        if self._asked_at is None:
            self._asked_at = now
        return now - self._asked_at >= WAIT_S

    def fleet(self, own: float) -> float:
        """The fleet's time at vessel time `own` (time.time()), the correction brought up to
        date with the latest estimate (common.network.clock.TimeBase)."""
        return own + self.base.update(own, self._estimate, self.stepping)

    def now(self) -> float:
        """The fleet's time now (the correction brought up to date: the first sleep of a run
        is already on the fleet's time)."""
        return self.fleet(time.time())

    def close(self) -> None:
        """Stop the requests (at the latest when the process exits)."""
        atexit.unregister(self.close)
        self._stop.set()
        self._answered.set()
        self._thread.join(CLOSE_WAIT_S)

    def stats(self) -> dict[str, Any]:
        """What the vessel's stats say of its clock (merged into metrics.json's `clocks`)."""
        with self._lock:
            est, n = self._estimate, len(self._exchanges)
        b = self.base
        own = time.time()

        def ms(x: float) -> float | None:
            return round(x * 1e3, 3) if math.isfinite(x) else None

        return {
            "corrected": b.correct,
            "exchanges": n,
            "bad_replies": self.bad_replies,
            # as of now, the drift carried from the last exchange: beside the correction now
            "offset_ms": None if est is None else ms(est.offset_at(own)),
            "uncertainty_ms": None if est is None else ms(est.uncertainty),
            "drift_ppm": None if est is None else round(est.drift * 1e6, 1),
            "correction_ms": ms(b.correction),
            "correction_min_ms": ms(b.lowest),
            "correction_max_ms": ms(b.highest),
            "first_reply_s": None if self.first_reply_s is None else round(self.first_reply_s, 3),
        }
