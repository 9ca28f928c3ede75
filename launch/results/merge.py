"""Merging the vessels' own logs into a run's trajectory.csv and metrics.json, and
`flotilla merge` for vessels that were started by hand (on one machine or several)."""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from flotilla.agents.vessel_log import READ_BLOCK, read_log_blocks, read_stats, stats_path
from flotilla.common.formation.graph import LEADER
from flotilla.common.results.link_traffic import link_traffic
from flotilla.common.results.record import (
    DIAGNOSTICS,
    NO_LAW,
    RunRecord,
    Track,
    message_columns,
)
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire.messages import StateMessage
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.commands_file import (
    Commands,
    add_commands_argument,
    apply_commands_argument,
    commands_document,
)
from flotilla.launch.inputs.flags import (
    EXIT_SAFETY_VIOLATION,
    add_fail_on_violation_argument,
    verdict_exit,
)
from flotilla.launch.inputs.network_flags import add_network_arguments, apply_network_arguments
from flotilla.launch.inputs.scenario_file import keep_with_run, load_scenario
from flotilla.launch.inputs.sea_flags import add_sea_arguments, apply_sea_arguments
from flotilla.launch.results.bad_rows import UNUSABLE_STATS, screen, usable_stats
from flotilla.launch.results.clocks import clock_lines, clock_summary
from flotilla.launch.results.files import (
    RunFilesWriter,
    intervention_tracker,
    metrics_document,
    run_approach,
    run_leader_tracking,
    run_metrics,
    step_blocks,
    summary_table,
    violated,
    write_metrics,
)
from flotilla.launch.results.run_dir import (
    MERGE_FILES,
    RECORDING_RRD,
    add_force_argument,
    claim,
)

MISSES_WARN = 0.01  # realtime: the summary warns above this share of missed deadlines
RECORDING = RECORDING_RRD


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "merge",
        help="merge the vessels' own logs of a run started by hand",
        description="Read DIR/vessels/<id>.msgs and .json of every vessel of the scenario (copy "
        "them into one DIR from each machine) and write DIR/trajectory.csv and "
        "DIR/metrics.json, as `flotilla run` does. Exit code 0 converged, 1 not converged, "
        f"2 bad input, {EXIT_SAFETY_VIOLATION} with --fail-on-violation: two vessels came "
        "closer than the safety distance.",
    )
    p.add_argument("scenario", help="the scenario the vessels ran")
    p.add_argument("run_dir", type=Path, help="the directory holding vessels/")
    p.add_argument("--plot", action="store_true", help="write DIR/errors.png and DIR/paths.png")
    add_force_argument(p)
    add_fail_on_violation_argument(p)
    add_network_arguments(p)
    add_sea_arguments(p)
    add_commands_argument(p)
    p.set_defaults(handler=run)


def merge_run(
    scenario: Scenario,
    out: Path,
    clock: str | None,
    extra: dict[str, Any],
    started: float | None = None,
    recording: bool = False,
    partial: bool = False,
    commands: Commands | None = None,
) -> dict[str, Any] | None:
    """Write trajectory.csv and metrics.json (and with `recording`, recording.rrd) from the
    vessels' logs; None if there are none. A vessel's rows that cannot be of this run are left
    out, counted per vessel and reason on stderr and in metrics.json's `bad_rows`. `partial`:
    the run was stopped, so it is not converged whatever its errors; `commands`: those the
    scenario was commanded with, shown in the recording."""
    logs = gather_logs(scenario, out)
    bad_rows = {str(v): {"total": sum(c.values()), **c} for v, c in logs.bad.items() if c}
    for name, c in bad_rows.items():
        reasons = ", ".join(f"{n} {why}" for why, n in c.items() if why != "total")
        print(f"merge: vessel {name}: left out {c['total']} bad rows ({reasons})", file=sys.stderr)
    record = logs.columns.record()
    if record is None:
        return None
    stats, last_sent = logs.stats, logs.last_sent
    clock = clock or next((s["clock"] for s in stats.values()), "lockstep")
    # the metrics last: a run killed while merging has no metrics.json (trajectory.csv and
    # recording.rrd are renamed into place whole, agents.atomic_file)
    write_record(out, scenario, record, recording, commands)
    counts = dict(zip(record.vessels, record.present.sum(axis=0).tolist(), strict=True))
    complete = all(n == scenario.steps + 1 for n in counts.values())
    firsts = [s["first_step_wall"] for s in stats.values() if s.get("first_step_wall")]
    wall = max(0.0, last_sent - min(firsts)) if firsts else 0.0
    doc_extra: dict[str, Any] = {
        "complete": complete,
        "rows_per_vessel": {str(v): n for v, n in counts.items()},
        "bad_rows": bad_rows,
        "launch_to_first_step_s": (max(firsts) - started) if firsts and started else None,
        **extra,
        "neighbours": {
            str(v): {
                "events": s.get("neighbour_events", []),
                "links": {e: {k: x for k, x in c.items() if k not in _RANGES}
                          for e, c in s.get("links", {}).items()},
                "down_steps": s.get("down_steps", 0),
                "fault": s.get("fault"),
            }
            for v, s in stats.items()
            if v != LEADER
        },
    }
    if clock == "realtime":
        doc_extra["links"] = {
            e: {**a, **_traffic(stats, e, scenario)}
            for s in stats.values() for e, a in s.get("link_age", {}).items()
        }
        fields = ("deadline_misses", "late_steps", "worst_overrun_ms", "bad_messages", "rejected")
        doc_extra["vessels"] = {
            str(v): {k: s.get(k, 0) for k in fields} for v, s in stats.items()
        }
        misses = sum(s.get("deadline_misses", 0) for s in stats.values())
        doc_extra["deadline_miss_rate"] = misses / max(1, sum(counts.values()))
        doc_extra["clocks"] = clock_summary(stats, scenario.dt)
    filtered = intervention_tracker(scenario)
    filtered.add(record)
    doc = metrics_document(
        scenario,
        clock,
        run_metrics(scenario, record),
        wall,
        doc_extra,
        run_approach(scenario, record),
        filtered.result(),
        leader=run_leader_tracking(scenario, record),
    )
    if partial or not complete:
        doc["converged"] = False
    write_metrics(out / "metrics.json", doc)
    return doc


_RANGES = ("heard_steps",)  # a link's raw step ranges: metrics.json says what they add up to


def _traffic(stats: dict[int, dict[str, Any]], link: str, scenario: Scenario) -> dict[str, Any]:
    """What link "i<-j" carried (common.results.link_traffic), from j's and i's stats."""
    i, j = (int(v) for v in link.split("<-"))
    sender, receiver = stats.get(j), stats.get(i)
    if sender is None or receiver is None or "sent" not in sender:
        return {}
    return link_traffic(sender["sent"], receiver["links"].get(link, {}), scenario.dt,
                        (scenario.steps + 1) * scenario.dt)


class RunColumns:
    """A run as arrays [step, vessel] of every step of the scenario, allocated before the first
    log is read and filled a vessel's messages at a time: what a merge holds is these arrays
    (some 150 bytes a message) and one block of one vessel's messages, never every vessel's
    messages, nor a copy of the run per vessel."""

    def __init__(self, vessels: Sequence[int], steps: int) -> None:
        self.vessels = tuple(sorted(vessels))
        self.column = {v: c for c, v in enumerate(self.vessels)}
        shape = (steps + 1, len(self.vessels))
        self.present = np.zeros(shape, dtype=bool)
        self.t = np.full(shape, np.nan)
        self.pose = np.full((*shape, 3), np.nan)
        self.nu = np.full((*shape, 3), np.nan)
        self.diagnostics = np.full((*shape, len(DIAGNOSTICS)), np.nan)
        self.law = np.full(shape, NO_LAW, dtype=np.int8)

    def fill(self, vessel: int, msgs: Sequence[StateMessage]) -> None:
        """Put messages of `vessel`, of steps 0 .. steps, in its column. A step given again
        replaces the one before (a resumed vessel re-sends the steps after its last flush)."""
        m = message_columns(msgs)
        # of each step the last given: its first in the reversed order
        _, first = np.unique(m.step[::-1], return_index=True)
        last = len(m.step) - 1 - first
        r, c = m.step[last], self.column[vessel]
        self.present[r, c] = True
        self.t[r, c] = m.t[last]
        self.pose[r, c] = m.pose[last]
        self.nu[r, c] = m.nu[last]
        self.diagnostics[r, c] = m.diagnostics[last]
        self.law[r, c] = m.law[last]

    def record(self) -> RunRecord | None:
        """The record of the steps some vessel gave (a view of the arrays unless a step in
        between is missing from every log); None if no vessel gave any."""
        rows = np.flatnonzero(self.present.any(axis=1))
        if len(rows) == 0:
            return None
        lo, hi = int(rows[0]), int(rows[-1]) + 1
        pick: slice | np.ndarray = slice(lo, hi) if hi - lo == len(rows) else rows
        steps = np.arange(len(self.present), dtype=np.int64)[pick]
        track = Track(self.vessels, steps, self.present[pick], self.t[pick], self.pose[pick])
        return RunRecord(track, self.nu[pick], self.diagnostics[pick], self.law[pick])


@dataclass
class GatheredLogs:
    """Every vessel's log and figures of a run, as a merge reads them."""

    columns: RunColumns
    bad: dict[int, Counter[str]] = field(default_factory=dict)  # rows left out, per reason
    stats: dict[int, dict[str, Any]] = field(default_factory=dict)  # the usable figures
    last_sent: float = -math.inf  # the wall time of the last message kept


def gather_logs(scenario: Scenario, out: Path, block: int = READ_BLOCK) -> GatheredLogs:
    """Read DIR/vessels/<id>.msgs and .json of every vessel of the scenario, `block` messages
    of one vessel at a time, into one RunColumns."""
    vessels = scenario.formation.vessels
    logs = GatheredLogs(RunColumns(vessels, scenario.steps))
    for v in vessels:
        # the rows screened out first, then the records unread, as one counter per vessel
        screened: Counter[str] = Counter()
        unread: Counter[str] = Counter()
        for part in read_log_blocks(out, v, block):
            mine, bad = screen(scenario, v, part.messages)
            screened.update(bad)
            unread.update(part.bad)
            if mine:
                logs.last_sent = max(logs.last_sent, max(m.sent_wall for m in mine))
                logs.columns.fill(v, mine)
        logs.bad[v] = screened + unread
        s = read_stats(out, v)
        if s is not None and usable_stats(s):
            logs.stats[v] = s
        elif stats_path(out, v).exists():
            logs.bad[v][UNUSABLE_STATS] += 1
    return logs


def write_record(out: Path, scenario: Scenario, record: RunRecord, recording: bool,
                 commands: Commands | None = None) -> None:
    """trajectory.csv, and with `recording` recording.rrd (its `commands` shown), from the
    record a block of steps at a time, as `simulate` writes them."""
    with RunFilesWriter(out, scenario, recording, commands) as files:
        for block in step_blocks(record):
            files.write(block)


def rejection_lines(doc: dict[str, Any]) -> list[str]:
    """One line per link that rejected messages (by reason), and per follower that stopped."""
    out = []
    for v, n in doc.get("neighbours", {}).items():
        for name, c in n.get("links", {}).items():
            rejected = c.get("rejected") or {}
            if rejected:
                reasons = ", ".join(f"{r} {k}" for r, k in sorted(rejected.items()))
                out.append(f"link {name}: {sum(rejected.values())} messages rejected ({reasons})")
        if n.get("fault"):
            out.append(f"vessel {v} stopped: {n['fault']}")
    return out


def report(doc: dict[str, Any], out: Path, plot: bool, f: TextIO | None = None) -> None:
    """The summary table, the figures if asked, and the list of what the run directory holds."""
    f = f or sys.stdout
    print(summary_table(doc), file=f)
    if doc["mode"] == "realtime":
        print(f"{'link':>8}  {'age p50':>9}  {'p99':>9}  {'max':>9}  {'sent':>8}  {'lowest':>8}"
              f"  {'on air':>12}  {'missing':>7}", file=f)
        for name, a in doc["links"].items():
            print(
                f"{name:>8}  {a['p50_ms']:>6} ms  {a['p99_ms']:>6} ms  {a['max_ms']:>6} ms"
                + _traffic_cells(a),
                file=f,
            )
        for v, s in doc["vessels"].items():
            print(
                f"vessel {v}: {s['deadline_misses']} deadline misses ({s['late_steps']} steps "
                f"late, command held), worst overrun {s['worst_overrun_ms']} ms, "
                f"{s['bad_messages']} bad messages",
                file=f,
            )
        rate = doc["deadline_miss_rate"]
        if rate > MISSES_WARN:
            print(
                f"warning: the fleet missed {rate:.1%} of its deadlines: the machine could not "
                "keep up (late vessels held their commands, see law 'late' in trajectory.csv)",
                file=f,
            )
    for line in clock_lines(doc):
        print(line, file=f)
    for line in rejection_lines(doc):
        print(line, file=f)
    written = ["trajectory.csv", "metrics.json"]
    if (out / RECORDING).exists():
        written.append(RECORDING)
    if plot:
        from flotilla.launch.results.figures import write_figures

        written += [p.name for p in write_figures(out)]
    incomplete = "" if doc["complete"] else " (incomplete: some steps are missing)"
    print(f"wrote {', '.join(str(out / w) for w in written)}{incomplete}", file=f)


def _traffic_cells(a: dict[str, Any]) -> str:
    """A link's send rate (mean and lowest), its bytes on the air and the messages that never
    arrived, as the summary's columns; blank where the run has no such figures."""
    if "rate_hz" not in a:
        return ""
    low = "—" if a["min_rate_hz"] is None else f"{a['min_rate_hz']:.1f}"
    return (f"  {a['rate_hz']:>5.1f} Hz  {low:>5} Hz  {a['on_air_kbit_s']:>5.1f} kbit/s"
            f"  {a['missing']:>7}")


def run(args: argparse.Namespace) -> int:
    scenario = apply_network_arguments(load_scenario(args.scenario, check_reference=False), args)
    scenario = apply_sea_arguments(scenario, args)
    scenario, commands = apply_commands_argument(scenario, args, "merge")  # what the run replayed
    if not (args.run_dir / "vessels").is_dir():
        raise UsageError(f"{args.run_dir}: no vessels/ directory of vessel logs")
    # a recording too, unless an observer made one of the run as it went
    observed = (args.run_dir / "observer.json").exists()
    # the vessels' logs and the observer's recording are what is merged: never removed
    claim(
        args.run_dir, (*MERGE_FILES, *(() if observed else (RECORDING,))), args.force, elsewhere=""
    )
    keep_with_run(args.scenario, args.run_dir)
    extra = {} if commands is None else {"commands": commands_document(commands, scenario.dt)}
    doc = merge_run(scenario, args.run_dir, None, extra, recording=not observed,
                    commands=commands)
    if doc is None:
        raise UsageError(f"{args.run_dir}: no vessel logs of scenario {scenario.name!r}")
    report(doc, args.run_dir, args.plot)
    return verdict_exit(doc["converged"], violated(doc), args.fail_on_violation)
