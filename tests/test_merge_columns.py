"""A merge reads each vessel's log a block at a time into arrays of the whole run
(launch/results/merge.py, agents/vessel_log.py read_log_blocks): the same messages, the same
records left out, the same record as one builder of every message, whatever the block."""

from __future__ import annotations

import random
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np

from flotilla.agents.vessel_log import (
    CUT_SHORT,
    NOT_A_MESSAGE,
    UNREADABLE,
    read_log_blocks,
    read_log_checked,
)
from flotilla.common.results.record import DIAGNOSTICS, RecordBuilder, RunRecord
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire.messages import StateMessage, encode
from flotilla.launch.results.merge import RunColumns, gather_logs


def _packed(x: object) -> bytes:
    return msgpack.packb(x, use_bin_type=True)


def _write_log(out: Path, vessel: int, records: list[bytes]) -> None:
    (out / "vessels").mkdir(parents=True, exist_ok=True)
    (out / "vessels" / f"{vessel}.msgs").write_bytes(b"".join(records))


def _of(rows: list[StateMessage], vessel: int) -> list[StateMessage]:
    return [m for m in rows if m.vessel == vessel]


def assert_same_record(a: RunRecord | None, b: RunRecord) -> None:
    assert a is not None
    assert a.vessels == b.vessels
    for x, y in (
        (a.steps, b.steps),
        (a.present, b.present),
        (a.track.t, b.track.t),
        (a.track.pose, b.track.pose),
        (a.nu, b.nu),
        (a.diagnostics, b.diagnostics),
        (a.law, b.law),
    ):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x, y, equal_nan=True)


def test_a_log_read_in_blocks_is_every_message_and_every_bad_record(
    tmp_path: Path, paper_rows: list[StateMessage]
) -> None:
    mine = _of(paper_rows, 2)[:40]
    records = [_packed(encode(m)) for m in mine]
    records.insert(17, _packed(42))  # msgpack, not a message
    records.append(_packed(encode(mine[0]))[:30])  # killed mid-write
    _write_log(tmp_path, 2, records)
    blocks = list(read_log_blocks(tmp_path, 2, 7))
    assert [len(b.messages) for b in blocks] == [7, 7, 7, 7, 7, 5]
    assert [m for b in blocks for m in b.messages] == mine
    assert sum((b.bad for b in blocks), Counter()) == {NOT_A_MESSAGE: 1, CUT_SHORT: 1}
    whole = read_log_checked(tmp_path, 2)
    assert whole.messages == mine and whole.bad == {NOT_A_MESSAGE: 1, CUT_SHORT: 1}


def test_a_record_cut_after_its_header_is_cut_short(
    tmp_path: Path, paper_rows: list[StateMessage]
) -> None:
    m = _of(paper_rows, 1)[0]
    record = _packed(encode(m))
    header = 2 if record[0] == 0xC4 else 3  # bin 8 or bin 16: a header and its length
    _write_log(tmp_path, 1, [record, record[:header]])
    read = read_log_checked(tmp_path, 1)
    assert read.messages == [m]
    assert read.bad == {CUT_SHORT: 1}


def test_unreadable_bytes_end_a_log_and_no_log_is_no_message(
    tmp_path: Path, paper_rows: list[StateMessage]
) -> None:
    mine = _of(paper_rows, 3)[:5]
    _write_log(tmp_path, 3, [_packed(encode(m)) for m in mine[:3]] + [b"\xc1"] +
               [_packed(encode(m)) for m in mine[3:]])
    read = read_log_checked(tmp_path, 3)
    assert read.messages == mine[:3] and read.bad == {UNREADABLE: 1}
    assert list(read_log_blocks(tmp_path, 9)) == []


def test_columns_filled_a_vessel_at_a_time_equal_one_builder_of_every_message(
    paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    rng = random.Random(3)
    # no vessel gave steps 100-104 nor any after 2000: the record has no such rows
    rows = [m for m in paper_rows if not 100 <= m.step < 105 and m.step <= 2000]
    # a vessel re-sends some steps, changed: the last given is kept
    again = [m._replace(pose=(m.pose[0] + 1.0, *m.pose[1:])) for m in rng.sample(rows, 30)]
    given = rows + again
    columns = RunColumns(paper.formation.vessels, paper.steps)
    for v in paper.formation.vessels:
        mine = _of(given, v)
        for lo in range(0, len(mine), 333):  # blocks of a vessel's log, in its order
            columns.fill(v, mine[lo : lo + 333])
    builder = RecordBuilder(paper.formation.vessels)
    builder.add(given)
    assert_same_record(columns.record(), builder.take())
    assert RunColumns(paper.formation.vessels, paper.steps).record() is None


def test_columns_of_a_run_that_stopped_are_a_view_of_its_steps(
    paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    columns = RunColumns(paper.formation.vessels, paper.steps)
    for v in paper.formation.vessels:
        columns.fill(v, [m for m in _of(paper_rows, v) if 10 <= m.step < 1500 - v])
    record = columns.record()
    assert record is not None
    assert record.steps[0] == 10 and record.steps[-1] == 1499
    assert np.shares_memory(record.track.pose, columns.pose)  # not a copy of the run


def test_a_merge_in_small_blocks_reads_what_one_block_reads(
    tmp_path: Path, paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    for v in paper.formation.vessels:
        mine = _of(paper_rows, v)
        records = [_packed(encode(m)) for m in mine]
        # bad rows and re-sent steps across the blocks' edges
        records.insert(500, _packed(encode(mine[3]._replace(t=99.0))))
        records.insert(900, _packed(encode(mine[800]._replace(nu=(0.5, 0.0, 0.0)))))
        records.insert(1200, _packed("not a message"))
        _write_log(tmp_path, v, records)
    small = gather_logs(paper, tmp_path, block=7)
    whole = gather_logs(paper, tmp_path, block=10**6)
    assert_same_record(small.columns.record(), whole.columns.record())  # type: ignore[arg-type]
    for v in paper.formation.vessels:
        assert list(small.bad[v].items()) == list(whole.bad[v].items())
        assert small.bad[v] == {"time not its step's": 1, NOT_A_MESSAGE: 1}
    assert small.last_sent == whole.last_sent
    record = whole.columns.record()
    assert record is not None
    # step 800 given again after it, changed: the later one is the run's
    assert np.array_equal(record.nu[800], np.tile([0.5, 0.0, 0.0], (len(record.vessels), 1)))


def test_a_merge_keeps_what_the_safety_filter_did(tmp_path: Path) -> None:
    """head_on's vessel logs, gathered: the filter's columns (its change to each input, its
    status and contact) are the run's, as simulate's record has them."""
    from flotilla.common.results.record import SAFETY, record_of
    from flotilla.common.simulation.fleet import simulate
    from flotilla.launch.inputs.scenario_file import load_scenario

    sc = load_scenario("head_on")
    rows = simulate(sc, "scalar")  # the compiled engine has no filter yet
    for v in sc.formation.vessels:
        _write_log(tmp_path, v, [_packed(encode(m)) for m in _of(rows, v)])
    record = gather_logs(sc, tmp_path).columns.record()
    expected = record_of(rows, sc.formation.vessels)
    assert_same_record(record, expected)
    assert record is not None
    status = record.diagnostics[:, 1:, DIAGNOSTICS.index("safety_status")]
    assert (status > 0).any()  # the filter acted in head_on: the columns are not all zero
    assert len(SAFETY) == 4 and DIAGNOSTICS[-4:] == SAFETY
