"""The files every run mode writes: trajectory.csv, metrics.json, and the terminal table."""

from __future__ import annotations

import csv
import itertools
import json
import math
import time
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flotilla.agents import atomic_file
from flotilla.common.results.interventions import (
    FilterCounts,
    Interventions,
    InterventionTracker,
    contact_name,
    seen_by,
)
from flotilla.common.results.leader_tracking import TRACKING_EDGE, leader_tracking
from flotilla.common.results.metrics import EdgeMetrics, FleetMetrics, as_track, fleet_metrics
from flotilla.common.results.proximity import ClosestApproach, closest_approach
from flotilla.common.results.record import (
    BLOCK_MESSAGES,
    DIAGNOSTICS,
    LAW_CODE,
    NO_LAW,
    SAFETY,
    Columns,
    RecordBuilder,
    RunRecord,
    Runtime,
    Track,
    merge_tracks,
    messages,
    record_of,
)
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate_records
from flotilla.common.wire.messages import LAWS, StateMessage
from flotilla.launch.results.sea_summary import sea_document, sea_line

if TYPE_CHECKING:
    from flotilla.launch.inputs.commands_file import Commands

# a row: the message's time, vessel, pose and velocity, its controller's diagnostics (the
# safety filter's among them) and its law; the leader's diagnostics and law are empty
COLUMNS = ("t", "vessel", "x", "y", "theta", "vx", "vy", "omega", *DIAGNOSTICS, "law")
_FIRST_DIAGNOSTIC = COLUMNS.index("tau1")
_LAW = COLUMNS.index("law")
# columns a trajectory.csv written before the safety filter lacks: read as NaN
OPTIONAL_COLUMNS = frozenset(SAFETY)


def write_trajectory(path: Path, rows: RunRecord | Iterable[StateMessage]) -> None:
    with TrajectoryWriter(path) as w:
        w.write(rows if isinstance(rows, RunRecord) else record_of(rows))


def step_blocks(record: RunRecord, block_messages: int = BLOCK_MESSAGES) -> Iterator[RunRecord]:
    """The record as views of consecutive steps, about `block_messages` messages each: the
    blocks a simulation's records come in (common.results.record.record_blocks), so that a
    whole record is written as a simulation's is."""
    tr, rt = record.track, record.runtime
    n = max(1, block_messages // max(1, len(tr.vessels)))
    for lo in range(0, len(tr.steps), n):
        s = slice(lo, lo + n)
        track = Track(tr.vessels, tr.steps[s], tr.present[s], tr.t[s], tr.pose[s])
        runtime = None if rt is None else Runtime(rt.links, rt.deadline_misses[s],
                                                  rt.link_age_s[s], rt.send_hz[s])
        yield RunRecord(track, record.nu[s], record.diagnostics[s], record.law[s], runtime)


class TrajectoryWriter:
    """trajectory.csv, written a record (or a block of one) at a time: one row per vessel per
    step in (step, vessel) order, so blocks must come in step order. Floats are repr(), which
    reads back to the same float; the leader's controller columns are empty. The text is what
    csv.writer writes (\r\n line ends, nothing to quote). It is written as PATH.partial and
    renamed to PATH when closed: a killed run leaves no cut trajectory.csv."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.f = atomic_file.partial_path(path).open("w", newline="")
        self.f.write(",".join(COLUMNS) + _EOL)

    def write(self, record: RunRecord) -> None:
        tr = record.track
        r, c = np.nonzero(tr.present)
        for lo in range(0, len(r), _BLOCK_ROWS):
            self.f.write(_lines(record, r[lo : lo + _BLOCK_ROWS], c[lo : lo + _BLOCK_ROWS]))

    def close(self) -> None:
        self.f.close()
        atomic_file.commit(self.path)

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if exc_type is None:
            self.close()
        else:  # an unfinished file is not a result
            self.f.close()
            atomic_file.discard(self.path)


class RunFilesWriter:
    """trajectory.csv and, with a recording, recording.rrd, written a block of steps at a time
    as a run's records come (simulate as it steps, the launcher's merge as it reads the logs):
    the text and the Rerun columns of one block are all that is made at once. It keeps the
    time each file took (csv_s, recording_s). `commands`: those the scenario was commanded
    with, shown in the recording (observer.mission_view)."""

    def __init__(self, out: Path, scenario: Scenario, recording: bool,
                 commands: Commands | None = None) -> None:
        from flotilla.launch.results.run_dir import RECORDING_RRD, TRAJECTORY_CSV

        self.csv_s = self.recording_s = 0.0
        self.logger = None
        if recording:
            from flotilla.observer.mission_view import show_mission
            from flotilla.observer.rerun_log import open_recording

            self.logger = open_recording(scenario, out / RECORDING_RRD)
            if commands is not None:
                show_mission(self.logger, commands.records, commands.refusals)
        self.csv = TrajectoryWriter(out / TRAJECTORY_CSV)

    def write(self, block: RunRecord) -> None:
        t0 = time.perf_counter()
        self.csv.write(block)
        t1 = time.perf_counter()
        if self.logger is not None:
            self.logger.log(block)
        self.csv_s += t1 - t0
        self.recording_s += time.perf_counter() - t1

    def __enter__(self) -> RunFilesWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        t0 = time.perf_counter()
        self.csv.__exit__(exc_type, *rest)
        t1 = time.perf_counter()
        if exc_type is None and self.logger is not None:
            from flotilla.observer.rerun_log import close_recording

            close_recording(self.logger)
        self.csv_s += t1 - t0
        self.recording_s += time.perf_counter() - t1


_EOL = "\r\n"
# rows turned into text, or read back from it, at a time: their strings (some 2 kB a row)
# are what a block costs, so 8,192 rows hold some 16 MB whatever the run (65,536: 130 MB)
_BLOCK_ROWS = 1 << 13
_NO_DIAGNOSTICS = "," * (len(COLUMNS) - 9)


def _lines(record: RunRecord, r: np.ndarray, c: np.ndarray) -> str:
    tr = record.track

    def reprs(a: np.ndarray) -> Iterator[str]:
        return map(repr, a.tolist())

    names = np.array([str(v) for v in tr.vessels], dtype=object)
    pose, nu = tr.pose[r, c], record.nu[r, c]
    head = map(
        ",".join,
        zip(
            reprs(tr.t[r, c]),
            names[c].tolist(),
            *(reprs(pose[:, k]) for k in range(3)),
            *(reprs(nu[:, k]) for k in range(3)),
            strict=True,
        ),
    )
    law = record.law[r, c]
    has = np.nonzero(law != NO_LAW)[0]
    tail = np.full(len(r), _NO_DIAGNOSTICS, dtype=object)
    if len(has):
        diag = record.diagnostics[r[has], c[has]]
        laws = np.array(LAWS, dtype=object)[law[has]].tolist()
        tail[has] = list(
            map(",".join, zip(*(reprs(diag[:, k]) for k in range(len(DIAGNOSTICS))), laws,
                              strict=True))
        )
    return "".join(map("{},{}\r\n".format, head, tail.tolist()))


def read_record(path: Path, dt: float, vessels: Iterable[int] | None = None) -> RunRecord:
    """trajectory.csv as a record (of `vessels`, default every vessel in the file); one written
    before the safety filter, without its columns, reads with them NaN. Raises KeyError for
    another missing column, ValueError for an unreadable value."""
    builder: RecordBuilder | None = None if vessels is None else RecordBuilder(vessels)
    parts: list[Columns] = []
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ValueError("empty file")
        index = [header.index(name) if name in header else -1 for name in COLUMNS]
        for name, i in zip(COLUMNS, index, strict=True):
            if i < 0 and name not in OPTIONAL_COLUMNS:
                raise KeyError(name)
        while block := list(itertools.islice(reader, _BLOCK_ROWS)):
            parts.append(_parse(block, index, dt))
    if builder is None:
        found = {int(v) for p in parts for v in np.unique(p.vessel)}
        builder = RecordBuilder(found or {0})
    for p in parts:
        builder.add_columns(p)
    return builder.take()


def _parse(rows: list[list[str]], index: list[int], dt: float) -> Columns:
    cols = [[row[i] for row in rows] if i >= 0 else [] for i in index]

    def floats(k: int) -> np.ndarray:
        return np.array(list(map(float, cols[k])), dtype=float)

    t = floats(0)
    laws = cols[_LAW]
    has = np.array([bool(x) for x in laws], dtype=bool)
    diag = np.full((len(rows), len(DIAGNOSTICS)), np.nan)
    law = np.full(len(rows), NO_LAW, dtype=np.int8)
    sel = np.nonzero(has)[0].tolist()
    if sel:
        for k in range(len(DIAGNOSTICS)):
            if index[_FIRST_DIAGNOSTIC + k] >= 0:  # an optional column left out stays NaN
                diag[sel, k] = [float(cols[_FIRST_DIAGNOSTIC + k][i]) for i in sel]
        try:
            law[sel] = [LAW_CODE[laws[i]] for i in sel]
        except KeyError as exc:
            raise ValueError(f"unknown law {exc.args[0]!r}") from None
    return Columns(
        np.rint(t / dt).astype(np.int64),
        np.array(list(map(int, cols[1])), dtype=np.int64),
        t,
        np.stack([floats(2), floats(3), floats(4)], axis=1),
        np.stack([floats(5), floats(6), floats(7)], axis=1),
        diag,
        law,
    )


def read_trajectory(path: Path, dt: float) -> list[StateMessage]:
    """Rows of trajectory.csv as messages (derivatives not recorded: zero)."""
    return messages(read_record(path, dt))


def simulated_track(scenario: Scenario) -> Track:
    """Where the simulated fleet was at every step, without keeping its messages."""
    return merge_tracks([b.track for b in simulate_records(scenario)])


def run_metrics(
    scenario: Scenario, rows: Track | RunRecord | Iterable[StateMessage]
) -> FleetMetrics:
    return fleet_metrics(
        scenario.formation,
        rows,
        scenario.metrics.tolerance_m,
        scenario.metrics.final_window_s,
        scenario.schedule,
    )


def run_leader_tracking(
    scenario: Scenario, rows: Track | RunRecord | Iterable[StateMessage]
) -> EdgeMetrics | None:
    """A real leader's tracking of its reference (common.results.leader_tracking), as
    metrics.json's `leader_tracking` keeps it; None for a virtual leader."""
    tracking = leader_tracking(scenario, rows)
    return None if tracking is None else tracking.metrics


# metrics.json holds every pair's closest approach for fleets of up to ALL_PAIRS_VESSELS
# vessels (1,225 pairs), otherwise the CLOSEST_PAIRS closest; the terminal shows SHOWN_PAIRS
ALL_PAIRS_VESSELS = 50
CLOSEST_PAIRS = 20
SHOWN_PAIRS = 3


def run_approach(
    scenario: Scenario, rows: Track | RunRecord | Iterable[StateMessage]
) -> ClosestApproach:
    """The closest approach of the run's pairs of hulls (common.results.proximity; the virtual
    leader is none, a real one is), as metrics.json keeps it."""
    track = as_track(scenario.formation, rows).hulls(scenario.leader.vessel is not None)
    keep = None if len(track.vessels) <= ALL_PAIRS_VESSELS else CLOSEST_PAIRS
    s = scenario.safety
    return closest_approach(track, s.hull_radius_m, s.safety_distance_m, keep)


def approach_document(a: ClosestApproach) -> dict[str, Any]:
    """metrics.json's `closest_approach`: per pair "a-b" (closest first) the distance,
    clearance and time; the closest pair; the pairs closer than the safety distance."""

    def pair(p: Any) -> dict[str, Any]:
        return {"distance_m": p.distance_m, "clearance_m": p.clearance_m, "t_s": p.t_s}

    closest = a.closest
    return {
        "hull_radius_m": a.hull_radius_m,
        "safety_distance_m": a.safety_distance_m,
        "fleet_pairs": a.pair_count,
        "every_pair": a.every_pair,
        "closest": None if closest is None else {"pair": closest.name, **pair(closest)},
        "violation_count": a.violation_count,
        "violations": [p.name for p in a.violations],
        "pairs": {p.name: pair(p) for p in a.pairs},
    }


def intervention_tracker(scenario: Scenario) -> InterventionTracker:
    """What metrics.json's `safety_filter` is computed with, fed the run's records
    (common.results.interventions)."""
    return InterventionTracker(scenario.formation.vessels, scenario.dt)


def interventions_document(scenario: Scenario, i: Interventions) -> dict[str, Any]:
    """metrics.json's `safety_filter`: whether the filter was on; for the fleet and per
    follower the vessel-steps with the filter's status, those active (and their time, s, and
    share), the interventions (runs of active steps), the fallback steps; per contact the time
    active (s), most first: the fleet's CLOSEST_PAIRS most, each vessel's every one."""
    dt = i.dt

    def totals(c: FilterCounts) -> dict[str, Any]:
        return {**c._asdict(), "active_s": c.active_steps * dt,
                "active_fraction": c.active_fraction}

    return {
        "on": scenario.safety.filter.on,
        **totals(i.counts),
        "contacts": [
            {"vessel": v, "contact": seen_by(v, c), "active_s": n * dt}
            for v, c, n in i.contacts()[:CLOSEST_PAIRS]
        ],
        "vessels": {
            str(v.vessel): {
                **totals(v.counts),
                "contacts": {contact_name(v.vessel, c): n * dt for c, n in v.contacts},
            }
            for v in i.vessels
        },
    }


def metrics_document(
    scenario: Scenario,
    mode: str,
    m: FleetMetrics,
    wall_time_s: float,
    extra: Mapping[str, Any] | None = None,
    approach: ClosestApproach | None = None,
    interventions: Interventions | None = None,
    *,
    leader: EdgeMetrics | None,
) -> dict[str, Any]:
    """metrics.json of a run: `m` its formation metrics; `leader` a real leader's tracking of
    its reference (run_leader_tracking), None for a virtual leader, whose `leader_tracking` is
    then null: every run mode passes it, so that no real leader's run goes without it."""
    doc: dict[str, Any] = {
        "scenario": scenario.name,
        "mode": mode,
        "dt": scenario.dt,
        "duration": scenario.duration,
        "steps": scenario.steps,
        "tolerance_m": scenario.metrics.tolerance_m,
        "settle_time_s": m.settle_time_s,
        "final_error_m": _finite(m.final_error_m),
        "max_error_m": _finite(m.max_error_m),
        "converged": m.converged,
        "wall_time_s": wall_time_s,
        "real_time_factor": scenario.duration / wall_time_s if wall_time_s > 0 else None,
        "edges": {
            name: _errors_document(e) for name, e in m.edges.items()
        },
        "leader_tracking": None if leader is None else _errors_document(leader),
        **sea_document(scenario),
    }
    if approach is not None:
        doc["closest_approach"] = approach_document(approach)
    if interventions is not None:
        doc["safety_filter"] = interventions_document(scenario, interventions)
    doc.update(extra or {})
    return doc


def _errors_document(e: EdgeMetrics) -> dict[str, Any]:
    """An edge's (or the leader's tracking) settle time, final and maximum error."""
    return {
        "settle_time_s": e.settle_time_s,
        "final_error_m": _finite(e.final_error_m),
        "max_error_m": _finite(e.max_error_m),
    }


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def write_metrics(path: Path, doc: Mapping[str, Any]) -> None:
    """metrics.json, whole or not at all; written last, it marks a run's results complete.
    Non-finite numbers are written as null: JSON has no NaN (allow_nan=False would rather
    raise than write a file other tools cannot read)."""
    atomic_file.write_text(path, json.dumps(_json_safe(doc), indent=2, allow_nan=False) + "\n")


def _json_safe(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def _fmt(x: float | None, unit: str, scale: float = 1.0, digits: int = 3) -> str:
    return "never" if x is None else f"{x * scale:.{digits}f} {unit}"


def summary_table(doc: Mapping[str, Any]) -> str:
    lines = [
        f"{doc['scenario']} ({doc['mode']}): {doc['steps']} steps of {doc['dt']} s, "
        f"wall {doc['wall_time_s']:.2f} s",
        *filter(None, [sea_line(doc)]),
        f"{'edge':>8}  {'settle':>10}  {'final':>11}  {'max':>9}",
    ]
    lines += [_errors_row(name, e) for name, e in doc["edges"].items()]
    verdict = "converged" if doc["converged"] else "NOT converged"
    lines.append(_errors_row("fleet", doc) + f"  {verdict} (tolerance {doc['tolerance_m']} m)")
    if doc.get("leader_tracking"):
        lines.append(_errors_row("leader", doc["leader_tracking"])
                     + f"  vessel 0 on its reference, {TRACKING_EDGE} (not in the fleet's row)")
    if "closest_approach" in doc:
        lines += approach_lines(doc["closest_approach"])
    if "safety_filter" in doc:
        lines.append(filter_line(doc["safety_filter"]))
    if "commands" in doc:
        lines += command_lines(doc["commands"])
    return "\n".join(lines)


def _errors_row(name: str, e: Mapping[str, Any]) -> str:
    """A row of the summary's table: the settle time, final and maximum error of `e`."""
    return (
        f"{name:>8}  {_fmt(e['settle_time_s'], 's', digits=2):>10}  "
        f"{_fmt(e['final_error_m'], 'mm', 1000.0):>11}  {_fmt(e['max_error_m'], 'm'):>9}"
    )


def command_lines(c: Mapping[str, Any]) -> list[str]:
    """The commands a run replayed (metrics.json's `commands`, launch.inputs.commands_file):
    a line saying how many, then one per accepted command (its effective step and time) and
    one per refused one (when, and why)."""
    accepted, refused = c["accepted"], c["refused"]
    lines = [f"commands ({'scripted' if c['scripted'] else 'recorded'}, {c['source']}): "
             f"{len(accepted)} accepted" + (f", {len(refused)} refused" if refused else "")]
    lines += [f"  step {a['step']:>7}  t = {a['t_s']:8.2f} s  {a['what']}" for a in accepted]
    lines += [f"  refused       t = {r['at_s']:8.2f} s  {r['what']}: {r['reason']}"
              for r in refused]
    return lines


TOO_CLOSE = "TOO CLOSE"


def violated(doc: Mapping[str, Any]) -> bool:
    """Whether the run of metrics.json `doc` had a pair closer than the safety distance."""
    return bool(doc.get("closest_approach", {}).get("violation_count", 0))


def approach_lines(ca: Mapping[str, Any]) -> list[str]:
    """The SHOWN_PAIRS closest pairs, each closer than the safety distance flagged TOO CLOSE,
    and a line saying whether any pair came closer than the safety distance."""
    safety, hull = ca["safety_distance_m"], ca["hull_radius_m"]
    lines = [f"{'pair':>8}  {'closest':>10}  {'clearance':>11}  {'at':>9}"]
    for name, p in itertools.islice(ca["pairs"].items(), SHOWN_PAIRS):
        flag = ""
        if p["distance_m"] < safety:
            flag = f"  {TOO_CLOSE}" + (" (hulls overlap)" if p["clearance_m"] < 0 else "")
        lines.append(
            f"{name:>8}  {_fmt(p['distance_m'], 'm'):>10}  {_fmt(p['clearance_m'], 'm'):>11}  "
            f"{_fmt(p['t_s'], 's', digits=2):>9}{flag}"
        )
    n = ca["violation_count"]
    if n == 0:
        lines.append(
            f"  safety: no pair closer than {safety:g} m (hull radius {hull:g} m, "
            f"{ca['fleet_pairs']} pairs)"
        )
        return lines
    c = ca["closest"]
    names = ca["violations"][:10]
    more = f", ... ({n - len(names)} more)" if n > len(names) else ""
    lines.append(
        f"{TOO_CLOSE}: {n} pair{'s' if n > 1 else ''} closer than the safety distance "
        f"{safety:g} m: {', '.join(names)}{more}; closest {c['pair']} at "
        f"{c['distance_m']:.3f} m, t = {c['t_s']:.2f} s"
    )
    return lines


def filter_line(f: Mapping[str, Any]) -> str:
    """The safety filter in one line: "safety filter: active 1.7 % of vessel-steps, 6
    interventions, 0 fallback steps; most: 1-2 0.43 s, 2-1 0.41 s, 3-obstacle 0 0.20 s"."""
    if not f["on"]:
        return "safety filter: off"
    n = f["interventions"]
    line = (
        f"safety filter: active {_percent(f['active_fraction'])} of vessel-steps, "
        f"{n} intervention{'' if n == 1 else 's'}, {f['fallback_steps']} fallback "
        f"step{'' if f['fallback_steps'] == 1 else 's'}"
    )
    most = [f"{c['contact']} {c['active_s']:.2f} s" for c in f["contacts"][:SHOWN_PAIRS]]
    return line + (f"; most: {', '.join(most)}" if most else "")


def _percent(x: float) -> str:
    """A share as a percentage, to a tenth, or to two figures below that (never a 0.0 % that
    is not none)."""
    if 0.0 < x < 0.001:
        return f"{100.0 * x:.2g} %"
    return f"{100.0 * x:.1f} %"
