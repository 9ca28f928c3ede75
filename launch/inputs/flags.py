"""Argument types for the command line's numeric and path flags: each rejects what it cannot
use (NaN, inf, absurd magnitudes, a file where a directory goes) with the range it wanted,
while argparse parses, so a bad flag gives one line and exit 2 before any process starts.

A flag that overrides a scenario field takes that field's range from common.scenario.bounds,
so a flag and a file agree.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

from flotilla.common.scenario.bounds import FIELDS, Bound

# --start-at: a realtime run's wall-clock start. A restarted vessel is handed the run's own
# start, which may lie as far back as the longest run (common.scenario.bounds.TIME_S); a start
# further off than this is a typo or an attack on the clock arithmetic (1e300 overflows it).
START_WINDOW_S = 2 * 86_400.0
MAX_PID = 2**22  # Linux's largest pid_max (--exit-with-parent)


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def bounded(bound: Bound) -> Callable[[str], float]:
    """An argparse type: a float within `bound`."""

    def parse(text: str) -> float:
        x = _float(text)
        problem = bound.problem(x)
        if problem is not None:
            raise argparse.ArgumentTypeError(problem)
        return x

    return parse


def field_flag(field: str) -> Callable[[str], float]:
    """An argparse type for a flag that overrides the scenario field `field`."""
    return bounded(FIELDS[field])


def count(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer within [low, high]."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= n <= high:
            shown = text if len(text) <= 20 else f"an integer of {len(text)} digits"
            raise argparse.ArgumentTypeError(f"{shown} is out of range: must be within "
                                             f"[{low}, {high}]")
        return n

    return parse


def start_time(text: str) -> float:
    """--start-at: Unix time, or now+SECONDS, within START_WINDOW_S of now."""
    now = time.time()
    offset = text.startswith("now+")
    x = _float(text[4:] if offset else text)
    when = now + x if offset else x
    if not (math.isfinite(when) and abs(when - now) <= START_WINDOW_S):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected Unix time or now+SECONDS within {START_WINDOW_S / 86_400:g} "
            "days of now"
        )
    return when


def dir_problem(path: Path) -> str | None:
    """Why `path` cannot be an output directory (one there, or one that can be made), or
    None."""
    if path.exists() and not path.is_dir():
        return f"{path}: is a file, not a directory"
    return _unwritable(path, path)


def file_problem(path: Path) -> str | None:
    """Why `path` cannot be written as a file, or None."""
    if path.is_dir():
        return f"{path}: is a directory, not a file"
    return _unwritable(path.parent, path)


def _unwritable(path: Path, shown: Path) -> str | None:
    """The nearest existing ancestor of `path` (itself, if it exists) must be a writable
    directory: then `path` and whatever goes under it can be made."""
    here = path.absolute()
    while not here.exists():
        here = here.parent
    if not here.is_dir():
        return f"{shown}: {here} is a file, not a directory"
    if not os.access(here, os.W_OK | os.X_OK):
        return f"{shown}: cannot write in {here} (permission denied)"
    return None


def _path_type(problem_of: Callable[[Path], str | None]) -> Callable[[str], Path]:
    def parse(text: str) -> Path:
        problem = problem_of(Path(text))
        if problem is not None:
            raise argparse.ArgumentTypeError(problem)
        return Path(text)

    return parse


out_dir = _path_type(dir_problem)  # argparse types for --out
out_file = _path_type(file_problem)


def add_lease_argument(p: argparse.ArgumentParser) -> None:
    """--lease-ms, for a process of a fleet file with `lease_ms` (the launcher passes it on)."""
    from flotilla.common.network.placement import MAX_LEASE_MS, MIN_LEASE_MS

    p.add_argument(
        "--lease-ms",
        dest="lease_ms",
        type=count(MIN_LEASE_MS, MAX_LEASE_MS),
        default=None,
        metavar="MS",
        help="Zenoh session lease: a link silent for this long is closed (and redialled); "
        "the same on every process of a fleet (default 10000)",
    )


# --fail-on-violation: the exit code of a run (or a study) in which two vessels came closer than
# the scenario's safety distance; 0-3 are taken (converged, not converged, bad input, a vessel
# process failed: launch.cli)
EXIT_SAFETY_VIOLATION = 4


def add_fail_on_violation_argument(p: argparse.ArgumentParser, what: str = "the run") -> None:
    """--fail-on-violation, for a command that writes a run's (or a study's) results."""
    p.add_argument(
        "--fail-on-violation",
        action="store_true",
        help=f"exit {EXIT_SAFETY_VIOLATION} if two vessels of {what} came closer than the "
        "scenario's safety distance ([safety] safety_distance_m), after writing every result "
        "(default: the exit code says whether the formation converged, whatever the distance)",
    )


def verdict_exit(ok: bool, violated: bool, fail_on_violation: bool) -> int:
    """The exit code of a run or study that wrote its results: EXIT_SAFETY_VIOLATION for a
    violation where asked to fail on one, else 0 where `ok` (converged), 1 where not."""
    if fail_on_violation and violated:
        return EXIT_SAFETY_VIOLATION
    return 0 if ok else 1
