"""`flotilla observe`: the one process that subscribes to the whole fleet and talks to Rerun.

It records DIR/recording.rrd and, given a viewer's gRPC address, streams to it live. Vessels
never import rerun; the observer only listens to their `telemetry` keys (congestion control
DROP, no flow control), so a slow or absent viewer never slows a vessel down.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from agents import transport
from common import keys
from common.messages import MessageError, decode_batch
from launch.errors import UsageError
from launch.scenario_file import load_scenario

FLUSH_EVERY_S = 0.1
RECORDING = "recording.rrd"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "observe",
        help="record a running fleet to Rerun (and stream it to a viewer)",
        description="Subscribe to every vessel's telemetry and log it to DIR/recording.rrd and, "
        "with --connect-viewer, live to a Rerun viewer. Ends when every vessel's last step "
        "has been seen, or on SIGTERM / Ctrl-C.",
    )
    p.add_argument("scenario", help="scenario file, or the name of a bundled one")
    p.add_argument("--fleet", default=None, help="fleet name (default: the scenario's name)")
    p.add_argument("--out", type=Path, default=None, help="run directory (default runs/NAME)")
    p.add_argument(
        "--connect-viewer",
        default=None,
        metavar="URL",
        help="a viewer's gRPC address, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    p.add_argument("--exit-with-parent", type=int, default=None, help=argparse.SUPPRESS)
    transport.add_zenoh_arguments(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario, check_reference=False)
    fleet = args.fleet or scenario.name
    out: Path = args.out or Path("runs") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if args.exit_with_parent is not None:
        parent = args.exit_with_parent

        def watch() -> None:
            import os

            while not stop.wait(0.2):
                if os.getppid() != parent:
                    stop.set()

        threading.Thread(target=watch, daemon=True).start()

    # here, not at module level: every `flotilla` process imports this module, and vessel
    # processes must not pay for rerun (about 0.8 s and 90 MB)
    import rerun as rr

    from launch.rerun_log import FleetLogger, blueprint, recording

    rec = recording(scenario)
    sinks: list[Any] = [rr.FileSink(str(out / RECORDING))]
    if args.connect_viewer:
        sinks.append(rr.GrpcSink(args.connect_viewer))
    rec.set_sinks(*sinks, default_blueprint=blueprint(scenario))
    logger = FleetLogger(scenario, rec)
    logger.static()
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    bad = 0
    last_steps: dict[int, int] = {}
    try:
        with transport.session_scope(transport.options_from_args(args)) as session:
            transport.subscribe(
                session, keys.telemetry_key(fleet, "*"), lambda _k, payload: inbox.put(payload)
            )
            token = transport.declare_token(session, keys.observer_key(fleet))
            next_flush = time.monotonic() + FLUSH_EVERY_S
            while not stop.is_set():
                try:
                    payload = inbox.get(timeout=0.02)
                except queue.Empty:
                    payload = None
                while payload is not None:
                    try:
                        for m in decode_batch(payload):
                            logger.log(m)
                            last_steps[m.vessel] = max(m.step, last_steps.get(m.vessel, -1))
                    except MessageError:
                        bad += 1
                    try:
                        payload = inbox.get_nowait()
                    except queue.Empty:
                        payload = None
                if time.monotonic() >= next_flush:
                    logger.flush()
                    next_flush = time.monotonic() + FLUSH_EVERY_S
                if len(last_steps) == len(scenario.formation.vessels) and all(
                    s >= scenario.steps for s in last_steps.values()
                ):
                    break
            token.undeclare()
            # stopped: what has already arrived is still recorded
            while True:
                try:
                    batch = decode_batch(inbox.get_nowait())
                except queue.Empty:
                    break
                except MessageError:
                    bad += 1
                    continue
                for m in batch:
                    logger.log(m)
    except transport.TransportError as exc:
        raise UsageError(str(exc)) from None
    finally:
        logger.flush()
        rec.flush()
        rec.disconnect()
        (out / "observer.json").write_text(
            json.dumps(
                {
                    "logged": {str(v): n for v, n in sorted(logger.logged.items())},
                    "bad_messages": bad,
                    "viewer": args.connect_viewer,
                },
                indent=2,
            )
            + "\n"
        )
    print(
        f"observer: recorded {sum(logger.logged.values())} messages to {out / RECORDING}",
        file=sys.stderr,
    )
    return 0
