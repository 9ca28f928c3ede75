from __future__ import annotations

import os
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.common.wire.messages import StateMessage
from flotilla.launch.cli import compile_cache_dir

ROOT = Path(__file__).resolve().parents[1]
# the compiled kernel's cache, as `flotilla` uses it: the tests in this process and the commands
# they start compile it once between them (common.simulation.compiled)
os.environ["NUMBA_CACHE_DIR"] = compile_cache_dir()
SCENARIOS = ROOT / "launch" / "scenarios"


def scenario_data(name: str) -> dict[str, Any]:
    with (SCENARIOS / f"{name}.toml").open("rb") as f:
        return tomllib.load(f)


@pytest.fixture(scope="session")
def paper() -> Scenario:
    return parse_scenario(scenario_data("paper"), "paper")


@pytest.fixture(scope="session")
def paper_rows(paper: Scenario) -> list[StateMessage]:
    return simulate(paper)


@pytest.fixture
def hand_fleet(tmp_path: Path) -> Iterator[Any]:
    """Vessel processes started by hand (tests/hand_fleet.py), ended at teardown."""
    from tests.hand_fleet import HandFleet

    fleet = HandFleet(tmp_path)
    try:
        yield fleet
    finally:
        fleet.close()


# The tests that are not on the wall clock yield the CPU (nice) to those that are, which run
# beside them on another worker: a realtime fleet's steps are then not late for a test that
# merely computes. Raising a priority back needs root, as CI runs; elsewhere every test keeps
# the priority it was started with.
YIELDING_NICE = 10


def pytest_runtest_setup(item: pytest.Item) -> None:
    if os.geteuid() != 0:
        return
    on_the_clock = any(item.get_closest_marker(m) is not None for m in ("serial", "exclusive"))
    os.setpriority(os.PRIO_PROCESS, 0, 0 if on_the_clock else YIELDING_NICE)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests marked serial depend on the wall clock (realtime fleets, the network lab, a
    deliberately loaded machine): under pytest-xdist they all go to one worker, one at a time,
    so that no two of them ever share the machine; the other workers run everything else."""
    for item in items:
        if item.get_closest_marker("serial") is not None:
            item.add_marker(pytest.mark.xdist_group("wall_clock"))
