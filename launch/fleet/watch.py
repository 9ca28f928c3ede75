"""The launcher's watch over a running fleet: one tick every POLL_S, one handler per job, until
every vessel process of this host has ended (on the coordinator, every vessel of the fleet),
one has failed, or a signal stops the run.

Each tick, in order: play the scripted faults that are due; look at the children's exits; then,
on the coordinator, send the start once every vessel is up, give up on vessels that do not come
up or on a fleet that stops progressing, and every LINE_S warn of missed deadlines and print a
progress line; on another host of the fleet, only a line of its own processes.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

from flotilla.common.wire.messages import encode_float
from flotilla.launch.errors import UsageError
from flotilla.launch.fleet.faults import FaultScript
from flotilla.launch.fleet.fleet_state import Child, FleetState
from flotilla.launch.fleet.launch_config import LaunchConfig
from flotilla.launch.results.merge import MISSES_WARN

POLL_S = 0.05
LINE_S = 2.0  # between two progress lines
# realtime: start this long after the last vessel is up (the start message must reach every
# vessel before it is due: more vessels, more time)
START_MARGIN_S = 0.5
START_MARGIN_PER_VESSEL_S = 0.01
START_REPEAT_S = 2.0  # the start is sent again every tick until this long after it
UP_TIMEOUT_S = 60.0  # how long the vessels may take to come up, plus as much per vessel:
UP_TIMEOUT_PER_VESSEL_S = 1.0  # a process's start-up is about 0.3 s of CPU
HOSTS_UP_TIMEOUT_S = 300.0  # across hosts: the other hosts' launchers are started by hand
STALL_TIMEOUT_S = 60.0  # no progress for this long: stop the run


@dataclass(frozen=True)
class Tick:
    """What the fleet has reported, read at once under the state's lock."""

    alive: set[int]  # vessels whose alive token is up, on any host
    ready: set[int]  # vessels that have reported progress, -1 at least: their links are up
    running: set[int]  # vessels running: this host's by their process, others' by their token
    slowest: int  # the lowest step a running vessel has reported done (-1: none yet)
    misses: int  # deadline misses, summed over the fleet
    done: int  # steps done, summed over the fleet


class Watch:
    """The watch's state between ticks: the start, the timeouts, the progress lines."""

    def __init__(
        self,
        launch: LaunchConfig,
        state: FleetState,
        faults: FaultScript,
        vessels: list[int],
        start_pub: Any | None,
    ) -> None:
        """``vessels`` is the whole fleet; ``start_pub`` (None on a host that is not the
        fleet's coordinator) is where the start goes once every one of them is up."""
        self.launch = launch
        self.state = state
        self.faults = faults
        self.vessels = vessels
        self.local = set(launch.local_vessels)
        self.start_pub = start_pub
        now = time.monotonic()
        self.start_at: float | None = None  # the fleet's start, on the wall clock
        self.next_line = now + LINE_S
        self.last_progress, self.last_change = -2, now
        self.up_timeout = UP_TIMEOUT_S + UP_TIMEOUT_PER_VESSEL_S * len(vessels)
        if len(self.local) < len(vessels):
            self.up_timeout = max(self.up_timeout, HOSTS_UP_TIMEOUT_S)
        self.up_deadline = now + self.up_timeout
        self.warned: list[Child] = []  # observers whose failure was told
        self.misses_seen = MissWatch(len(vessels))

    def run(self) -> Child | None:
        """Wait until the run is over here (:meth:`_ended`): None, or the first child that
        failed (a signal also ends the wait, with None)."""
        while self.state.stop_signal is None:
            self._faults()
            failed, running_here = self._exits()
            if failed is not None:
                return failed
            tick = self._tick()
            if self._ended(running_here, tick):
                return None
            now = time.monotonic()
            if self.start_pub is None:  # another host starts the fleet and sees its progress
                self._host_line(tick, now)
            else:
                self._start(tick)
                self._up_timeout(tick, now)
                self._stall(tick, now)
                if now >= self.next_line:
                    self._miss_warning(tick)
                    self._progress_line(tick)
            if now >= self.next_line:
                self.next_line = now + LINE_S
            time.sleep(POLL_S)
        return None

    def _ended(self, running_here: bool, tick: Tick) -> bool:
        """Whether every vessel process of this host has ended and, on the coordinator, every
        other host's vessel too (seen by its alive token going away): the coordinator's router,
        clock and observer serve them until they are done. Ending with its own vessels cut
        another host's router-mode vessels off from their router mid-run."""
        if running_here:
            return False
        return self.start_pub is None or not tick.running - self.local

    def _faults(self) -> None:
        if self.start_at is not None:
            self.faults.act()

    def _exits(self) -> tuple[Child | None, bool]:
        """The first child that failed (a vessel, or the router), and whether a vessel still
        runs. The observer's failure is told once and let be; a child a fault killed is not
        one."""
        running = False
        for c in self.state.children:
            rc = c.proc.poll()
            if c.proc.pid in self.state.killed_on_purpose:
                continue
            if c.name == "observer":
                if rc not in (None, 0) and c not in self.warned:
                    print(
                        f"flotilla run: the observer (pid {c.proc.pid}) {c.describe_exit()}; "
                        "the fleet goes on without a live view",
                        file=sys.stderr,
                    )
                    self.warned.append(c)
                continue
            if rc is None:
                running = running or c.vessel is not None
            elif rc != 0 or c.vessel is None:
                return c, running
        return None, running

    def _tick(self) -> Tick:
        state = self.state
        with state.lock:
            alive = set(state.alive)
            running = {
                c.vessel for c in state.children if c.vessel is not None and c.proc.poll() is None
            }
            running |= alive - self.local  # another host's: seen by its alive token
            ready = set(state.progress)
            slowest = min(
                (state.progress.get(v, -1) for v in self.vessels if v in running), default=-1
            )
            misses = sum(state.misses.values())
            done = sum(max(0, state.progress.get(v, -1)) for v in self.vessels)
        return Tick(alive, ready, running, slowest, misses, done)

    def _host_line(self, tick: Tick, now: float) -> None:
        if now >= self.next_line and not self.launch.quiet:
            print(
                f"  host {self.launch.host}: {len(tick.running)}/{len(self.local)} vessel "
                "processes running",
                file=sys.stderr,
                flush=True,
            )

    def _start(self, tick: Tick) -> None:
        """Once every vessel is up: in realtime, when to start; in lockstep, go. The start is
        repeated for a while: a late link still gets it. In realtime every vessel must also be
        ready (progress -1: it has seen each in-neighbour's token, so their link is up): a
        vessel whose link to a neighbour came up after the start would begin holding, with no
        data from it, for as long as the link took (across hosts, up to a connect retry)."""
        assert self.start_pub is not None
        fleet = set(self.vessels)
        ready = self.launch.clock != "realtime" or tick.ready >= fleet
        if self.start_at is None and tick.alive >= fleet and ready:
            realtime = self.launch.clock == "realtime"
            margin = START_MARGIN_S + START_MARGIN_PER_VESSEL_S * len(self.vessels)
            self.start_at = time.time() + (margin if realtime else 0.0)
            self.faults.schedule(self.start_at)
            self.last_change = time.monotonic()  # the stall clock runs from the start
        if self.start_at is not None and time.time() < self.start_at + START_REPEAT_S:
            self.start_pub.put(encode_float(self.start_at))

    def _up_timeout(self, tick: Tick, now: float) -> None:
        if self.start_at is None and now > self.up_deadline:
            down = sorted(set(self.vessels) - tick.alive)
            if not down:  # every one up, some not ready (realtime)
                raise UsageError(
                    f"vessels {sorted(set(self.vessels) - tick.ready)} never saw every "
                    f"in-neighbour within {self.up_timeout:.0f} s: a link between them is down"
                )
            raise UsageError(f"vessels {down} did not come up within {self.up_timeout:.0f} s")

    def _stall(self, tick: Tick, now: float) -> None:
        """A fleet whose slowest running vessel has reported no new step for STALL_TIMEOUT_S
        since the start (or since its last new step) is stuck. Before the start no vessel
        steps, in either clock: vessels slow to come up are the up timeout's to judge."""
        if tick.slowest != self.last_progress:
            self.last_progress, self.last_change = tick.slowest, now
        elif self.start_at is not None and now - self.last_change > STALL_TIMEOUT_S:
            raise UsageError(f"no progress for {STALL_TIMEOUT_S:.0f} s at step {tick.slowest}")

    def _miss_warning(self, tick: Tick) -> None:
        if self.launch.clock != "realtime":
            return
        warning = self.misses_seen.update(tick.done, tick.misses)
        if warning:
            print(f"  warning: {warning}", file=sys.stderr, flush=True)

    def _progress_line(self, tick: Tick) -> None:
        if self.launch.quiet:
            return
        sc = self.launch.scenario
        t = max(tick.slowest, 0) * sc.dt
        print(
            f"  t = {t:6.2f} / {sc.duration:.2f} s   "
            f"({len(tick.alive)}/{len(self.vessels)} vessels up)",
            file=sys.stderr,
            flush=True,
        )


@dataclass
class MissWatch:
    """The fleet's deadline misses between two progress lines, from the vessels' reports (the
    steps and the misses of a report go together, so their ratio is the fleet's miss rate)."""

    vessels: int
    done: int = 0
    misses: int = 0

    def update(self, done: int, misses: int) -> str | None:
        """A warning if the fleet missed more than MISSES_WARN of its deadlines since the last
        call; `done` is the sum over the vessels of the steps they reported done."""
        steps = done - self.done
        if steps <= 0:
            return None
        rate = (misses - self.misses) / steps
        self.done, self.misses = done, misses
        if rate <= MISSES_WARN:
            return None
        return (
            f"the fleet missed {rate:.1%} of its deadlines over the last "
            f"{steps / self.vessels:.0f} steps: the machine cannot keep up (late vessels hold "
            "their commands)"
        )
