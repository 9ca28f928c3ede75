"""A vessel process from start to end: open its Zenoh session, run its clock's loop
(agents/lockstep.py or agents/realtime.py) around the shell, close.
"""

from __future__ import annotations

import gc
import signal
import sys

from flotilla.agents import transport
from flotilla.agents.lockstep import run_lockstep
from flotilla.agents.realtime import run_realtime
from flotilla.agents.shell import (
    HookFactory,
    ProcessOptions,
    Shell,
    Stepper,
    Stop,
    Stopped,
    install_stop_handlers,
)


def run_process(opts: ProcessOptions, stepper: Stepper, hook: HookFactory | None = None) -> int:
    """Open the session, run the clock's loop, close. Returns the process exit code. `hook`
    makes what the vessel does between its steps on the session (agents.shell.StepHook)."""
    stop = Stop()
    # The SIGCONT that ends a SIGSTOP tells a stopped vessel from a slow one (agents/realtime.py)
    # only if its handler has run by the time the main loop asks, so it must be the main
    # thread's: Zenoh's threads, made while the session opens, inherit it blocked. (Delivered to
    # one of them, the handler ran after the loop had taken a 1.5 s freeze for late steps: 1
    # run in 8 beside a busy core.)
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGCONT})
    install_stop_handlers(stop, opts.exit_with_parent)
    try:
        with transport.session_scope(opts.zenoh) as session:
            # the hook first (the leader's makes its first plan: up to a second of imports):
            # a vessel listens for its start, and counts what is wrong with one, once it can step
            made = None if hook is None else hook(session)
            shell = Shell(opts, stepper, session, stop)
            shell.hook = made
            # What start-up made (modules, the scenario, Zenoh's objects) lives for the whole
            # run: frozen, the collector's passes stop walking all of it every few steps. A
            # step makes no reference cycles; what it allocates is freed by reference counting
            # as before.
            gc.freeze()
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGCONT})
            try:
                (run_lockstep if opts.clock == "lockstep" else run_realtime)(shell)
            finally:
                if shell.hook is not None:
                    shell.hook.close()
                shell.close()
    except Stopped as exc:
        print(f"vessel {opts.vessel}: stopped: {exc}", file=sys.stderr)
        return 143
    return 0
