"""A run directory's own files: the names Flotilla writes there, and claiming a directory for a
new run, which refuses to replace an earlier run's results without --force and then removes
only those files (a user's own files in DIR or DIR/vessels stay).

Why remove at the start rather than write a whole new directory and swap it in: the vessel
processes, the observer and the launcher all write into DIR while the run goes on (DIR/vessels
is how a run started by hand is merged), and a user's files live beside the results. Removing
the old results first, then writing every result under a temporary name (agents.atomic_file)
with metrics.json last, means a killed run leaves no metrics.json at all, never an old one
beside a new, cut trajectory.csv.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from flotilla.agents.atomic_file import partial_path
from flotilla.launch.errors import UsageError

TRAJECTORY_CSV = "trajectory.csv"
METRICS_JSON = "metrics.json"
RECORDING_RRD = "recording.rrd"
RUN_MCAP = "run.mcap"  # `flotilla export --mcap`
FIGURES = ("errors.png", "paths.png")
# every file `run` or `simulate` writes in DIR: a new run replaces them all, so that nothing of
# an earlier run (an observer's summary, a process list) is left beside the new results
RUN_FILES = (
    METRICS_JSON,
    TRAJECTORY_CSV,
    RECORDING_RRD,
    *FIGURES,
    "scenario.toml",
    "observer.json",
    "processes.json",
    RUN_MCAP,  # made from the results by `export`: stale beside new ones
    "commands.jsonl",  # the operator's accepted commands (leader.operator_channel)
    "operator.json",  # where `flotilla command` finds the run (launch.operator)
)
# and recording.rrd if it makes one; an export of the results it replaces would be stale
MERGE_FILES = (METRICS_JSON, TRAJECTORY_CSV, *FIGURES, RUN_MCAP)
MONTE_CARLO_FILES = ("monte_carlo.json", "monte_carlo.png")
SWEEP_FILES = ("sweep.csv", "sweep.json", "sweep.md", "sweep.png")
VESSELS = "vessels"
# what the vessels, the observer and the launcher write in DIR/vessels: logs, figures, stderr
_VESSEL_FILE = re.compile(r"(\d+\.(msgs|json)|[\w.-]+\.stderr|viewer\.log)(\.partial)?")


def vessel_files(out: Path) -> list[Path]:
    """Flotilla's files in DIR/vessels (nothing else there is touched)."""
    d = out / VESSELS
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if p.is_file() and _VESSEL_FILE.fullmatch(p.name))


def claim(
    out: Path,
    names: Iterable[str],
    force: bool,
    vessels: bool = False,
    source: Path | None = None,
    elsewhere: str = " or choose another --out",
) -> None:
    """Make `out` ready for new results named `names` (and, with `vessels`, new vessel logs):
    if it holds any of them (or their partial files) from an earlier run, refuse with one
    line unless `force`, which removes those files and no others. `source`, the scenario file
    the run reads, is never removed (re-running DIR/scenario.toml into DIR); `elsewhere` ends
    the refusal with the other way out, if the command has one."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    keep = source.resolve() if source is not None else None
    files = [
        p
        for n in names
        for p in (out / n, partial_path(out / n))
        if p.is_file() and p.resolve() != keep
    ]
    logs = vessel_files(out) if vessels else []
    if (files or logs) and not force:
        found = sorted({p.name.removesuffix(".partial") for p in files})
        found += [f"{VESSELS}/ ({len(logs)} files)"] if logs else []
        raise UsageError(
            f"{out}: holds an earlier run's results ({', '.join(found)}); pass --force to "
            f"replace them (only Flotilla's files are removed){elsewhere}"
        )
    for p in [*files, *logs]:
        p.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create it: {exc.strerror}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: not writable")


def add_force_argument(p: Any) -> None:
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the results of an earlier run in DIR (only the files Flotilla writes; "
        "without it such a DIR is refused)",
    )


def claim_vessel_log(out: Path, vessel: int, force: bool) -> None:
    """For a vessel process started afresh (not --resume): its log appends, so an earlier
    run's log of the same vessel in DIR would be mixed into the new one; refuse it with one
    line unless `force`, which removes that vessel's log and figures only."""
    mine = [p for p in vessel_files(out) if p.name.split(".")[0] == str(vessel)]
    if any(p.suffix == ".msgs" and p.stat().st_size for p in mine) and not force:
        raise UsageError(
            f"{out / VESSELS}: holds an earlier run's log of vessel {vessel}; pass --force to "
            "replace it, --resume to carry on from it, or choose another --out"
        )
    for p in mine:
        p.unlink()
