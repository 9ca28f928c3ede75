"""The Zenoh key layout of a fleet, derived from vessel ids (pure).

flotilla/<fleet>/<id>/state      state stream to the vessel's out-neighbours
flotilla/<fleet>/<id>/telemetry  the same messages for observers (never flow-controlled)
flotilla/<fleet>/<id>/progress   lockstep flow control: the last step the vessel consumed
flotilla/<fleet>/<id>/presence   a follower's pose and velocity at each sensing instant, to
                                 every other follower (common/wire/presence.py)
flotilla/<fleet>/<id>/asks       lockstep: the presences a follower waits for and lost
flotilla/<fleet>/<id>/alive      liveliness token while the vessel process runs
flotilla/<fleet>/<id>/hears/<j>  realtime: what vessel <id> heard of in-neighbour j's state
                                 stream, for j's send rate (common/link/send_rate.py)
flotilla/<fleet>/<id>/clock      realtime: the vessel's clock requests to the coordinating
                                 launcher (common/wire/clock.py)
flotilla/<fleet>/<id>/clock_reply  the launcher's replies to them
flotilla/<fleet>/start           realtime: the wall-clock start time, from the launcher
flotilla/<fleet>/ros2/<topic>    the observer's ROS 2 view (common/ros2/view.py): a ROS topic
                                 name as zenoh-bridge-ros2dds maps it, under this prefix
flotilla/<fleet>/mission/command   the operator's commands (common/mission/wire.py): a Zenoh
                                 query to the leader's queryable, the reply its answer
flotilla/<fleet>/mission/accepted  each accepted command with its effective step, put by the
                                 leader (reliable) for every follower
flotilla/<fleet>/mission/state   the leader's queryable: the accepted commands so far
                                 (common/mission/state.py), for a follower that comes back

A command is a query, not a put, because each command needs its own answer and the answer must
come from the one process that decided it: a query's replies go back to the querier alone, on
the link it came by, and a querier with no queryable to reach (no leader, or one that access
control hides) hears nothing, which is what it must hear. The accepted key is a put: one
sample for every follower, the same for all. "mission" is never a vessel id (ids are
integers): vessel_of() is never given a mission key, and no mission key is ever put on a key a
vessel wildcard (`*/state`) subscribes to (the state key is only queried).
"""

from __future__ import annotations

import re

PREFIX = "flotilla"
_FLEET = re.compile(r"^[A-Za-z0-9_-]+$")


def check_fleet(fleet: str) -> str:
    if not _FLEET.match(fleet):
        raise ValueError(f"fleet name {fleet!r}: use letters, digits, '-' and '_' only")
    return fleet


def state_key(fleet: str, vessel: int) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/state"


def telemetry_key(fleet: str, vessel: int | str) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/telemetry"


def progress_key(fleet: str, vessel: int | str) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/progress"


def presence_key(fleet: str, vessel: int | str) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/presence"


def ask_key(fleet: str, vessel: int | str) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/asks"


def alive_key(fleet: str, vessel: int | str) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/alive"


def hears_key(fleet: str, receiver: int | str, sender: int | str) -> str:
    return f"{PREFIX}/{fleet}/{receiver}/hears/{sender}"


def clock_key(fleet: str, vessel: int | str) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/clock"


def clock_reply_key(fleet: str, vessel: int | str) -> str:
    return f"{PREFIX}/{fleet}/{vessel}/clock_reply"


def start_key(fleet: str) -> str:
    return f"{PREFIX}/{fleet}/start"


def observer_key(fleet: str) -> str:
    return f"{PREFIX}/{fleet}/observer"


def vessel_of(key: str) -> int:
    """The vessel id in a fleet key (`flotilla/<fleet>/<id>/...`)."""
    return int(key.split("/")[2])


def ros2_prefix(fleet: str) -> str:
    """The prefix of the ROS 2 view's keys: a bridge with this Zenoh `namespace` sees the topic
    /vessel_3/odom on the key <prefix>/vessel_3/odom."""
    return f"{PREFIX}/{fleet}/ros2"


def ros2_key(fleet: str, topic: str) -> str:
    """The key of a ROS 2 topic (`/vessel_3/odom`) in the fleet's view."""
    return ros2_prefix(fleet) + topic


def command_key(fleet: str) -> str:
    return f"{PREFIX}/{fleet}/mission/command"


def accepted_key(fleet: str) -> str:
    return f"{PREFIX}/{fleet}/mission/accepted"


def mission_state_key(fleet: str) -> str:
    return f"{PREFIX}/{fleet}/mission/state"
