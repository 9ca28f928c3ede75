"""The run as columns (common/results/record.py) and what is computed from it: metrics,
trajectory.csv."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from flotilla.common.results.metrics import EdgeSeries, edge_metrics, edge_series, fleet_metrics
from flotilla.common.results.record import (
    RecordBuilder,
    merge,
    merge_tracks,
    messages,
    record_blocks,
    record_of,
)
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate_steps
from flotilla.common.wire.messages import RuntimeInfo, StateMessage
from flotilla.launch.results.files import COLUMNS, read_record, read_trajectory, write_trajectory


def by_step(rows: list[StateMessage]) -> list[StateMessage]:
    return sorted(rows, key=lambda m: (m.step, m.vessel))


def test_a_record_holds_every_message_exactly(paper_rows: list[StateMessage]) -> None:
    back = messages(record_of(paper_rows))
    assert len(back) == len(paper_rows)
    for a, b in zip(by_step(paper_rows), back, strict=True):
        assert (a.vessel, a.step, a.t, a.pose, a.nu, a.diagnostics) == (
            b.vessel, b.step, b.t, b.pose, b.nu, b.diagnostics
        )


def test_blocks_of_a_simulation_merge_into_the_whole(paper: Scenario, paper_rows) -> None:
    blocks = list(record_blocks(simulate_steps(paper), paper.formation.vessels, 1000))
    assert len(blocks) == math.ceil((paper.steps + 1) / 200)  # 1000 messages of 5 vessels
    whole = record_of(paper_rows)
    merged = merge(blocks)
    for a, b in (
        (merged.steps, whole.steps),
        (merged.present, whole.present),
        (merged.track.pose, whole.track.pose),
        (merged.diagnostics, whole.diagnostics),
        (merged.law, whole.law),
        (merge_tracks([b.track for b in blocks]).pose, whole.track.pose),
    ):
        assert np.array_equal(a, b, equal_nan=True)


def test_builder_takes_any_order_keeps_the_last_copy_and_leaves_out_strangers(
    paper_rows: list[StateMessage],
) -> None:
    rows = paper_rows[:50]
    twice = rows[7]._replace(pose=(9.0, 9.0, 9.0))
    stranger = rows[3]._replace(vessel=77)
    builder = RecordBuilder({0, 1, 2, 3, 4})
    builder.add([*reversed(rows), twice, stranger])
    record = builder.take()
    assert len(record) == 50 and builder.ignored == 1
    assert np.array_equal(record.steps, np.arange(10))
    assert record.track.pose[record.steps.tolist().index(twice.step),
                             record.track.column[twice.vessel]].tolist() == [9.0, 9.0, 9.0]
    assert len(builder.take()) == 0  # take() empties it


def test_runtime_figures_by_link() -> None:
    def msg(vessel: int, step: int, ages: tuple[tuple[int, float], ...]) -> StateMessage:
        z = (0.0, 0.0, 0.0)
        return StateMessage(vessel, step, step * 0.01, 0.0, z, z, z, z, z, None,
                            RuntimeInfo(step, ages, 100.0 - 10 * vessel - step))

    builder = RecordBuilder({0, 1, 2}, [(1, 0), (2, 1), (2, 0)])
    builder.add([msg(0, 0, ()), msg(1, 0, ((0, 0.011),)), msg(2, 1, ((1, 0.012), (0, 0.013))),
                 msg(2, 2, ((5, 0.5),)),  # no link 2 <- 5: left out
                 msg(1, 2, ())._replace(runtime=None)])  # no figures: none
    rt = builder.take().runtime
    assert rt is not None
    assert rt.deadline_misses.tolist() == [[0, 0, -1], [-1, -1, 1], [-1, -1, 2]]
    assert np.array_equal(rt.send_hz, [[100.0, 90.0, np.nan], [np.nan, np.nan, 79.0],
                                       [np.nan, np.nan, 78.0]], equal_nan=True)
    assert np.array_equal(rt.link_age_s, [[0.011, np.nan, np.nan], [np.nan, 0.012, 0.013],
                                          [np.nan, np.nan, np.nan]], equal_nan=True)


def per_row_edge_series(sc: Scenario, rows: list[StateMessage]) -> list[EdgeSeries]:
    """The edge errors as the per-message code computed them before the record existed."""
    poses: dict[int, dict[int, tuple[float, float, float]]] = {v: {} for v in sc.formation.vessels}
    times: dict[int, float] = {}
    for r in rows:
        poses[r.vessel][r.step] = r.pose
        times[r.step] = r.t
    out = []
    for e in sc.formation.edges:
        pi, pj = poses[e.follower], poses[e.neighbour]
        steps = sorted(set(pi) & set(pj))
        pos, head = [], []
        for k in steps:
            dx = pi[k][0] - pj[k][0] - e.offset[0]
            dy = pi[k][1] - pj[k][1] - e.offset[1]
            d = math.hypot(dx, dy)
            pos.append(math.inf if math.isnan(d) else d)
            # the heading error within [-pi, pi)
            head.append((pi[k][2] - pj[k][2] - e.offset[2] + math.pi) % (2 * math.pi) - math.pi)
        out.append(EdgeSeries(e.name, np.array([times[k] for k in steps]), np.array(pos),
                              np.array(head)))
    return out


def test_vectorized_metrics_equal_the_per_row_computation(
    paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    # every other step of vessel 3 missing, as a lossy realtime run's record may be
    lossy = [m for m in paper_rows if not (m.vessel == 3 and m.step % 2)]
    for rows in (paper_rows, lossy):
        expected = per_row_edge_series(paper, rows)
        got = edge_series(paper.formation, record_of(rows, paper.formation.vessels))
        for a, b in zip(expected, got, strict=True):
            assert a.name == b.name
            assert np.array_equal(a.t, b.t)
            assert np.allclose(a.position, b.position, rtol=0, atol=1e-12)
            assert np.allclose(a.heading, b.heading, rtol=0, atol=1e-12)
            assert edge_metrics(a, 0.1, 5.0) == edge_metrics(b, 0.1, 5.0)
    m = fleet_metrics(paper.formation, record_of(paper_rows), 0.1, 5.0)
    assert m.converged and m.settle_time_s == max(
        edge_metrics(s, 0.1, 5.0).settle_time_s for s in per_row_edge_series(paper, paper_rows)
    )


def test_a_diverged_edge_counts_as_never_settled(paper: Scenario, paper_rows) -> None:
    rows = [m._replace(pose=(math.nan, 0.0, 0.0)) if m.vessel == 2 and m.step > 2000 else m
            for m in paper_rows]
    m = fleet_metrics(paper.formation, record_of(rows), 0.1, 5.0)
    assert m.edges["2<-1"].settle_time_s is None and m.edges["2<-1"].final_error_m == math.inf
    assert not m.converged


def old_trajectory_csv(path: Path, rows: list[StateMessage]) -> None:
    """trajectory.csv as the per-message writer wrote it, row by row."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for m in by_step(rows):
            d = m.diagnostics
            diag = ([""] * (len(COLUMNS) - 8) if d is None
                    else [*map(repr, d[:6]), *map(repr, d[7:]), d.law])
            w.writerow([repr(m.t), str(m.vessel), *map(repr, m.pose), *map(repr, m.nu), *diag])


def test_trajectory_csv_is_what_the_old_writer_wrote(tmp_path: Path, paper_rows) -> None:
    old, new = tmp_path / "old.csv", tmp_path / "new.csv"
    old_trajectory_csv(old, paper_rows)
    write_trajectory(new, record_of(paper_rows))
    assert new.read_bytes() == old.read_bytes()
    write_trajectory(new, paper_rows)  # messages are accepted too
    assert new.read_bytes() == old.read_bytes()


def test_trajectory_csv_reads_back_to_the_same_record(tmp_path: Path, paper_rows) -> None:
    path = tmp_path / "t.csv"
    record = record_of(paper_rows)
    write_trajectory(path, record)
    back = read_record(path, 0.01)
    for a, b in ((back.track.t, record.track.t), (back.track.pose, record.track.pose),
                 (back.nu, record.nu), (back.diagnostics, record.diagnostics),
                 (back.law, record.law), (back.steps, record.steps)):
        assert np.array_equal(a, b, equal_nan=True)
    assert read_trajectory(path, 0.01) == messages(record)
    only = read_record(path, 0.01, vessels={0, 4})
    assert only.vessels == (0, 4) and len(only) == 2 * 3001


def test_a_trajectory_csv_from_before_the_safety_filter_reads_with_its_columns_nan(
    tmp_path: Path, paper_rows
) -> None:
    from flotilla.common.results.record import DIAGNOSTICS, SAFETY

    path, old = tmp_path / "t.csv", tmp_path / "old.csv"
    record = record_of(paper_rows)
    write_trajectory(path, record)
    with path.open(newline="") as f, old.open("w", newline="") as g:
        rows = list(csv.reader(f))
        keep = [i for i, name in enumerate(rows[0]) if name not in SAFETY]
        csv.writer(g).writerows([[row[i] for i in keep] for row in rows])
    assert set(COLUMNS) - set(next(csv.reader(old.open()))) == set(SAFETY)
    back = read_record(old, 0.01)
    safety = [DIAGNOSTICS.index(name) for name in SAFETY]
    others = [k for k in range(len(DIAGNOSTICS)) if k not in safety]
    assert np.isnan(back.diagnostics[:, :, safety]).all()
    assert np.array_equal(back.diagnostics[:, :, others], record.diagnostics[:, :, others],
                          equal_nan=True)
    assert np.array_equal(back.law, record.law)
