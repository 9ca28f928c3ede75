"""The launcher's watch (launch/fleet/watch.py), one handler at a time, on a stub fleet: when it
starts the fleet, and which of its timeouts speaks when the fleet does not come up or stops."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import pytest

from flotilla.launch.errors import UsageError
from flotilla.launch.fleet.watch import STALL_TIMEOUT_S, Tick, Watch

VESSELS = [0, 1, 2]


class Recorder:
    def __init__(self) -> None:
        self.calls: list[Any] = []

    def put(self, payload: bytes) -> None:
        self.calls.append(payload)

    def schedule(self, start_at: float) -> None:
        self.calls.append(start_at)


def watch(clock: str) -> Watch:
    launch: Any = SimpleNamespace(local_vessels=VESSELS, clock=clock, quiet=True)
    return Watch(launch, state=Any, faults=Recorder(), vessels=VESSELS,  # type: ignore[arg-type]
                 start_pub=Recorder())


def tick(alive: list[int], slowest: int = -1, ready: list[int] | None = None) -> Tick:
    return Tick(set(alive), set(alive if ready is None else ready), set(VESSELS), slowest, 0, 0)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_fleet_slow_to_come_up_is_not_called_stalled_at_its_start(clock: str) -> None:
    """Vessels may take longer than the stall timeout to come up (the up timeout grows with
    the fleet): the stall clock runs from the start, not from the watch's first tick."""
    w = watch(clock)
    late = time.monotonic() + STALL_TIMEOUT_S + 10.0
    w._stall(tick([0, 1]), late)  # not all up yet, long after the first tick: no stall
    w._start(tick(VESSELS))
    assert w.start_at is not None and w.start_pub.calls  # type: ignore[union-attr]
    now = time.monotonic()
    w._stall(tick(VESSELS), now + 1.0)
    with pytest.raises(UsageError, match=f"no progress for {STALL_TIMEOUT_S:.0f} s at step -1"):
        w._stall(tick(VESSELS), now + STALL_TIMEOUT_S + 1.0)


def test_vessels_that_never_come_up_are_named_by_the_up_timeout() -> None:
    w = watch("lockstep")
    after = w.up_deadline + 1.0
    w._stall(tick([0, 2]), after)  # the stall timeout says nothing before the start
    with pytest.raises(UsageError, match=r"vessels \[1\] did not come up within 63 s"):
        w._up_timeout(tick([0, 2]), after)


def test_realtime_starts_only_once_every_vessel_has_seen_its_in_neighbours() -> None:
    """A vessel reports ready (progress -1) once every in-neighbour's token has reached it:
    their link is up. Realtime waits for it (a vessel whose link came up after the start would
    begin with no data); lockstep waits for each step's data anyway."""
    w = watch("realtime")
    w._start(tick(VESSELS, ready=[0, 1]))
    assert w.start_at is None and not w.start_pub.calls  # type: ignore[union-attr]
    with pytest.raises(UsageError, match=r"vessels \[2\] never saw every in-neighbour"):
        w._up_timeout(tick(VESSELS, ready=[0, 1]), w.up_deadline + 1.0)
    w._start(tick(VESSELS))
    assert w.start_at is not None
    lockstep = watch("lockstep")
    lockstep._start(tick(VESSELS, ready=[]))
    assert lockstep.start_at is not None


def test_progress_resets_the_stall_clock() -> None:
    w = watch("realtime")
    w._start(tick(VESSELS))
    now = time.monotonic()
    for k in range(1, 4):  # a new step every 50 s: never stalled
        w._stall(tick(VESSELS, slowest=k), now + 50.0 * k)
    with pytest.raises(UsageError, match="at step 3"):
        w._stall(tick(VESSELS, slowest=3), now + 150.0 + STALL_TIMEOUT_S + 1.0)


def test_the_coordinator_serves_the_fleet_until_every_host_s_vessels_are_done() -> None:
    """The coordinator's launcher holds the router, the clock and the observer for the whole
    fleet: its own vessels' end is not the run's while another host's vessel is still up (in
    router mode that vessel lost its router and waited forever for a neighbour's last steps).
    Another host's launcher ends with its own vessels."""
    launch: Any = SimpleNamespace(local_vessels=[0], clock="lockstep", quiet=True)
    coordinator = Watch(launch, state=Any, faults=Recorder(), vessels=VESSELS,  # type: ignore[arg-type]
                        start_pub=Recorder())
    others_up = Tick({1, 2}, {1, 2}, {1, 2}, 399, 0, 0)
    assert not coordinator._ended(running_here=True, tick=others_up)
    assert not coordinator._ended(running_here=False, tick=others_up)
    assert not coordinator._ended(False, Tick({2}, {1, 2}, {2}, 400, 0, 0))
    assert coordinator._ended(False, Tick(set(), {1, 2}, set(), -1, 0, 0))
    host: Any = SimpleNamespace(local_vessels=[1], clock="lockstep", quiet=True)
    elsewhere = Watch(host, state=Any, faults=Recorder(), vessels=VESSELS,  # type: ignore[arg-type]
                      start_pub=None)
    assert elsewhere._ended(False, others_up)
    assert not elsewhere._ended(True, others_up)
