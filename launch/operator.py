"""The operator's side of the channel: send a command to a running fleet, get the leader's
answer (docs/operations.md). For scripts as for `flotilla command`, which uses it:

    from flotilla.common.mission.commands import Hold, Speed
    from flotilla.launch.operator import Operator

    with Operator(Path("runs/paper")) as op:      # a `flotilla run` going on in runs/paper
        answer = op.send(Speed(0.5))              # Answer: .accepted, .step, .at_s, .reason
        print(describe(Speed(0.5), answer))

Where the fleet is (a Connection): a run directory, from DIR/operator.json, which `flotilla
run` writes as it starts (the fleet's name, the endpoint to dial, the operator's Zenoh config
in DIR/.secrets, which goes when the run ends); or a fleet file, its scenario and the
operator's credentials from `flotilla keys --hosts` (DIR/operator). The operator is a Zenoh
client of the leader (peer mode) or of the router (router mode): a client is served by the
process it dials, so no other link is needed.

A command is sent with a fresh request id and sent again with the same id until an answer
comes or the timeout runs out: the leader answers a request it has already decided with the
same answer and never applies it twice, so a reply lost on the way is made up for by the
next try. No answer at all (NoAnswer) says the leader did not answer in time: where the
request never reached it, nothing changed; where only the replies were lost, the leader's
commands.jsonl says what it accepted.
"""

from __future__ import annotations

import getpass
import json
import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

from flotilla.agents import atomic_file, transport
from flotilla.common.formation.graph import LEADER
from flotilla.common.mission.commands import Command, kind_name
from flotilla.common.mission.wire import (
    MAX_NAME,
    MAX_REQUEST_ID,
    Answer,
    Request,
    decode_answer,
    encode_request,
)
from flotilla.common.network import access
from flotilla.common.network.placement import Placement
from flotilla.common.wire import keys
from flotilla.common.wire.messages import MessageError
from flotilla.launch.errors import UsageError
from flotilla.launch.security.credentials import OPERATOR_DIR

CONNECTION_FILE = "operator.json"  # in a run directory, written by `flotilla run`
TIMEOUT_S = 10.0
TRY_S = 4.0  # one query's wait: longer than the leader's own (operator_channel.ANSWER_WITHIN_S)
PAUSE_S = 0.25  # between tries where there was no one to ask (the link still coming up)


class NoAnswer(TimeoutError):
    """No leader answered within the timeout."""


@dataclass(frozen=True)
class Connection:
    """How the operator reaches a fleet: its name, whom to dial, its Zenoh config (None: an
    insecure fleet, plain tcp/)."""

    fleet: str
    connect: tuple[str, ...]
    config: Path | None


def leader_endpoint(placement: Placement, router: bool, secure: bool) -> str:
    """What the operator dials: the router in router mode, else the leader itself."""
    return placement.endpoint(access.ROUTER if router else access.subject(LEADER), secure)


def write_connection(run_dir: Path, connection: Connection) -> None:
    """DIR/operator.json, for `flotilla command DIR`."""
    doc = {"fleet": connection.fleet, "connect": list(connection.connect),
           "config": None if connection.config is None else str(connection.config.absolute())}
    atomic_file.write_text(run_dir / CONNECTION_FILE, json.dumps(doc, indent=1) + "\n")


def run_connection(run_dir: Path) -> Connection:
    """The connection `flotilla run` wrote in ``run_dir``; UsageError (one line) if there is
    none or it is not usable."""
    path = run_dir / CONNECTION_FILE
    try:
        doc: Any = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"{run_dir}: no {CONNECTION_FILE}: not the directory of a `flotilla "
                         "run` on this host (across hosts, give the fleet file and --keys)"
                         ) from None
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: cannot read it: {exc}") from None
    fleet, connect, config = (doc.get(k) if isinstance(doc, dict) else None
                              for k in ("fleet", "connect", "config"))
    if (not isinstance(fleet, str) or not isinstance(connect, list) or not connect
            or not all(isinstance(e, str) for e in connect)
            or not isinstance(config, str | None)):
        raise UsageError(f"{path}: not a connection file (fleet, connect, config)")
    if config is not None and not Path(config).is_file():
        raise UsageError(f"{run_dir}: the run's credentials are gone ({config}): the run has "
                         "ended (its keys end with it)")
    return Connection(fleet, tuple(connect), None if config is None else Path(config))


def operator_config(keys_dir: Path) -> Path:
    """The operator's Zenoh config in ``keys_dir``: `flotilla keys`'s DIR/operator (or DIR
    itself, holding operator.json5)."""
    for config in (keys_dir / "operator.json5", keys_dir / OPERATOR_DIR / "operator.json5"):
        if config.is_file():
            return config
    raise UsageError(f"--keys {keys_dir}: no operator.json5 there nor in {OPERATOR_DIR}/ "
                     "(make the fleet's keys with `flotilla keys`)")


def fleet_connection(placement: Placement, fleet: str, keys_dir: Path) -> Connection:
    """A fleet across hosts (a fleet file's placement), with the operator's credentials."""
    config = operator_config(keys_dir)
    if keys.start_key(fleet) not in config.read_text():
        raise UsageError(f"--keys {config}: made for another fleet than {fleet!r}")
    return Connection(fleet, (leader_endpoint(placement, placement.zenoh == "router", True),),
                      config)


def default_name() -> str:
    """The operator's name in the leader's log: the user's login."""
    try:
        name = getpass.getuser()
    except (KeyError, OSError):
        return "operator"
    return name if name.isprintable() and 0 < len(name) <= MAX_NAME else "operator"


def describe(command: Command, answer: Answer) -> str:
    """The answer in one line."""
    kind = kind_name(command)
    if answer.accepted:
        return f"accepted: {kind} takes effect at step {answer.step} (t = {answer.at_s:.2f} s)"
    return f"refused: {kind}: {answer.reason}"


class Operator:
    """A session with the fleet's leader (closed by close(), or at the end of a with block)."""

    def __init__(self, target: Path | Connection, name: str | None = None,
                 timeout_s: float = TIMEOUT_S) -> None:
        self.connection = target if isinstance(target, Connection) else run_connection(target)
        self.name = name or default_name()
        self.timeout_s = timeout_s
        c = self.connection
        self.session = transport.open_session(
            transport.ZenohOptions("client", (), c.connect, c.config))

    def send(self, command: Command) -> Answer:
        """The leader's answer to ``command``; NoAnswer if none came within the timeout."""
        request = Request(secrets.randbelow(MAX_REQUEST_ID) + 1, self.name, command)
        payload = encode_request(request)
        key = keys.command_key(self.connection.fleet)
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            began = time.monotonic()
            for reply in self.session.get(key, payload=payload, timeout=min(TRY_S, left)):
                answer = _answer_of(reply, request.request_id)
                if answer is not None:
                    return answer
            if time.monotonic() - began < PAUSE_S:  # no one to ask yet: do not spin
                time.sleep(PAUSE_S)
        raise NoAnswer(f"no answer from the leader of fleet {self.connection.fleet!r} within "
                       f"{self.timeout_s:g} s (is the run going? if the command reached it, "
                       "its commands.jsonl says whether it was accepted)")

    def close(self) -> None:
        transport.close_session(self.session)

    def __enter__(self) -> Operator:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _answer_of(reply: zenoh.Reply, request_id: int) -> Answer | None:
    """The answer a reply carries to our request, or None (not one, or another's)."""
    sample = reply.ok
    if sample is None:
        return None
    try:
        answer = decode_answer(sample.payload.to_bytes())
    except MessageError:
        return None
    # 0: the leader could not read the request at all (its refusal says why)
    return answer if answer.request_id in (request_id, 0) else None
