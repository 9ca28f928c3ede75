"""The observer's ROS 2 view: the fleet's telemetry republished as ROS 2 messages over Zenoh.

Each block of telemetry the observer takes (every process.TAKE_EVERY_S) goes out as the
standard messages of common/ros2/view.py, CDR-encoded, one key per ROS topic under
keys.ros2_prefix (the layout zenoh-bridge-ros2dds maps topics to). Only every LIVE_PERIOD_S of
simulated time: a view for RViz and Foxglove, not a log (`flotilla export --mcap` has every
step). A follower's slot and errors go out for a step once it and its in-neighbours are in the
same block.

Why in the observer and not in each vessel: the observer already receives every vessel's
telemetry and is the one process allowed to see the whole fleet; publishing there needs one
grant and no change to the vessels, whose 10 ms step stays free of the encoding and the extra
puts (the costs: benchmarks/bench_ros2.py).
"""

from __future__ import annotations

import zenoh

from flotilla.agents import transport
from flotilla.common.results.record import RunRecord
from flotilla.common.ros2.topics import topics
from flotilla.common.ros2.view import FleetView
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire import keys

LIVE_PERIOD_S = 0.1


class Ros2Bridge:
    def __init__(self, session: zenoh.Session, scenario: Scenario, fleet: str) -> None:
        self.view = FleetView(scenario.formation, scenario.schedule)
        self.every = max(1, round(LIVE_PERIOD_S / scenario.dt))
        self.publishers = {
            t: transport.declare_view_publisher(session, keys.ros2_key(fleet, t))
            for t in topics(scenario.formation)
        }
        self.published = 0

    def publish(self, block: RunRecord) -> None:
        for msg in self.view.messages(block, self.every):
            self.publishers[msg.topic].put(msg.data)
            self.published += 1
