from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from common.config import Scenario, parse_scenario
from common.messages import StateMessage
from common.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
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
