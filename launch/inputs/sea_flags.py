"""Sea flags shared by `simulate`, `run`, `vessel`, `leader`, `observe` and `merge` (`sweep`
sweeps the same override: --current-speed, --current-towards).

`--current SPEED DIRECTION_DEG` overrides the scenario's [current]: its speed and the direction
it flows towards (the scenario's own slow variation, if any, is kept). `run` hands the flag on
to every vessel process, as it does the network flags, so that each sees the same sea, and to
the observer, whose recording draws it. A current
that a vessel type cannot make way against is refused as the scenario's [current] would be.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from flotilla.common.scenario.scenario import Scenario, with_current
from flotilla.common.scenario.sea import check_speeds, check_types
from flotilla.common.scenario.table import ScenarioError
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.flags import field_flag

# the parts of --current, each held to its scenario field's range
_CURRENT_PARTS = (("SPEED", "current.speed"), ("DIRECTION_DEG", "towards_deg"))


class _CurrentFlag(argparse.Action):
    """--current SPEED DIRECTION_DEG, each number within its field's range."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        parsed = []
        for (name, field), text in zip(_CURRENT_PARTS, values or (), strict=True):
            try:
                parsed.append(field_flag(field)(text))
            except argparse.ArgumentTypeError as exc:
                raise argparse.ArgumentError(self, f"{name} {exc}") from None
        setattr(namespace, self.dest, tuple(parsed))


def add_sea_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("the sea (overrides the scenario)")
    g.add_argument(
        "--current",
        nargs=2,
        action=_CurrentFlag,
        default=None,
        metavar=("SPEED", "DIRECTION_DEG"),
        help="a current of SPEED m/s flowing towards DIRECTION_DEG (degrees counter-clockwise "
        "from +x, as the scenario's towards_deg) instead of the scenario's [current]",
    )


def sea_argv(args: argparse.Namespace) -> list[str]:
    """The same flags, to hand on to the vessel processes."""
    if args.current is None:
        return []
    speed, towards = args.current
    return ["--current", repr(speed), repr(towards)]


def apply_sea_arguments(scenario: Scenario, args: argparse.Namespace) -> Scenario:
    """The scenario in the flags' sea, checked against its vessel types."""
    if args.current is None:
        return scenario
    speed, towards = args.current
    sc = in_current(scenario, speed, towards)
    check_sea(sc, f"--current {speed:g} {towards:g}")
    return sc


def in_current(scenario: Scenario, speed: float, towards_deg: float) -> Scenario:
    """The scenario in a current of `speed` m/s towards `towards_deg` (its variation kept),
    unchecked: see check_sea."""
    current = replace(scenario.sea.current, speed_m_s=speed, towards_deg=towards_deg)
    return with_current(scenario, current)


def check_sea(scenario: Scenario, flag: str) -> None:
    """The scenario's sea against its vessel types, as parsing checks the file's (common.
    scenario.sea.check_types, check_speeds); a problem is a usage error naming `flag`."""
    try:
        check_types(scenario.afloat, scenario.sea, scenario.dt)
        check_speeds(scenario.afloat, scenario.sea, scenario.duration, scenario.leader.path)
    except ScenarioError as exc:
        raise UsageError(f"{flag}: {exc.problem}") from None
