"""The safety filter's interventions (common/results/interventions.py) on hand-made records,
and how metrics.json and the summary report them (launch/results/files.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from flotilla.common.results.interventions import (
    CONTACT,
    STATUS,
    FilterCounts,
    Interventions,
    InterventionTracker,
    contact_name,
    interventions,
    seen_by,
)
from flotilla.common.results.record import DIAGNOSTICS, LAW_CODE, NO_LAW, RunRecord, Track
from flotilla.common.safety.filter import NO_CONTACT
from flotilla.launch.results.files import filter_line, step_blocks

N = math.nan  # a step at which the vessel's message is missing from the record
DT = 0.1


def record(status: dict[int, list[float]], contact: dict[int, list[float]] | None = None,
           vessels: tuple[int, ...] = (0, 1, 2)) -> RunRecord:
    """A record of `vessels` (0 the leader, without diagnostics) over len(status[v]) steps:
    each follower's filter status per step (N: no message), and its contact (0 by default)."""
    steps = len(next(iter(status.values())))
    shape = (steps, len(vessels))
    present = np.ones(shape, dtype=bool)
    diag = np.full((*shape, len(DIAGNOSTICS)), np.nan)
    law = np.full(shape, NO_LAW, dtype=np.int8)
    for c, v in enumerate(vessels):
        if v not in status:
            continue
        s = np.array(status[v], dtype=float)
        present[:, c] = ~np.isnan(s)
        diag[:, c, STATUS] = s
        diag[:, c, CONTACT] = (contact or {}).get(v, [0.0] * steps)
        law[:, c] = np.where(present[:, c], LAW_CODE["sliding"], NO_LAW)
    t = np.where(present, np.arange(steps)[:, None] * DT, np.nan)
    track = Track(vessels, np.arange(steps, dtype=np.int64), present, t, np.zeros((*shape, 3)))
    return RunRecord(track, np.zeros((*shape, 3)), diag, law)


def test_an_intervention_is_a_run_of_active_steps() -> None:
    rec = record({1: [0, 1, 1, 0, 2, 1, 0, 0], 2: [0] * 8},
                 {1: [0, 2, 2, 9, 2, -1, 9, 9]})
    (one, two) = interventions(rec, DT).vessels
    assert one.vessel == 1 and one.counts == FilterCounts(8, 4, 2, 1)
    assert one.counts.active_fraction == 0.5
    # the contact of a step that passed on (9) is no contact's
    assert one.contacts == ((2, 3), (-1, 1))
    assert (two.counts, two.contacts) == (FilterCounts(8, 0, 0, 0), ())


def test_a_missing_message_neither_ends_nor_begins_an_intervention() -> None:
    rec = record({1: [1, N, N, 1, 0, N, 1], 2: [N, 1, 1, N, 1, 0, N]})
    one, two = interventions(rec, DT).vessels
    assert one.counts == FilterCounts(4, 3, 2, 0)
    assert two.counts == FilterCounts(4, 3, 1, 0)


def test_the_fleet_is_the_sum_of_its_vessels_and_its_contacts_most_first() -> None:
    rec = record({1: [1, 1, 0, 1], 2: [1, 1, 1, 0]}, {1: [2, 2, 0, 0], 2: [-2, -2, 1, 0]})
    i = interventions(rec, DT)
    assert i.counts == FilterCounts(8, 6, 3, 0)
    assert Interventions(DT, ()).counts == FilterCounts(0, 0, 0, 0)
    # 1-2 and 2-obstacle 1 two steps each: by vessel; then the leader, as 1's contact 0
    assert i.contacts() == [(1, 2, 2), (2, -2, 2), (1, 0, 1), (2, 1, 1)]
    assert [seen_by(v, c) for v, c, _ in i.contacts()] == ["1-2", "2-obstacle 1", "1-0", "2-1"]


def test_an_active_step_that_no_contact_bound_counts_for_none() -> None:
    rec = record({1: [1, 1, 1, 0], 2: [0] * 4}, {1: [2, NO_CONTACT, 2, 0]})
    (one, _) = interventions(rec, DT).vessels
    assert one.counts == FilterCounts(4, 3, 1, 0) and one.contacts == ((2, 2),)


def test_contacts_are_named_as_their_vessel_saw_them() -> None:
    assert contact_name(1, 2) == "1-2" and contact_name(2, 1) == "2-1"
    assert contact_name(1, 0) == "1-0"  # the leader
    assert contact_name(3, -1) == "obstacle 0" and contact_name(3, -3) == "obstacle 2"
    assert seen_by(3, -1) == "3-obstacle 0" and seen_by(1, 2) == "1-2"


def test_the_leader_and_messages_without_the_filters_status_are_left_out() -> None:
    rec = record({1: [1, 1, 0], 2: [0, 1, 0]})
    diag = rec.diagnostics.copy()
    diag[:, 0, STATUS] = 1.0  # the leader's message has no diagnostics: never counted
    diag[:, 2, STATUS] = np.nan  # 2's from a trajectory.csv without the filter's columns
    rec = RunRecord(rec.track, rec.nu, diag, rec.law)
    (one,) = interventions(rec, DT).vessels
    assert (one.vessel, one.counts) == (1, FilterCounts(3, 2, 1, 0))


@pytest.mark.parametrize("block", [1, 2, 3, 5])
def test_blocks_give_the_whole_records_result(block: int) -> None:
    rng = np.random.default_rng(block)
    status = {v: rng.choice([0.0, 0.0, 1.0, 2.0, N], size=23).tolist() for v in (1, 2, 3)}
    contact = {v: rng.integers(-2, 4, size=23).astype(float).tolist() for v in (1, 2, 3)}
    rec = record(status, contact, vessels=(0, 1, 2, 3))
    tracker = InterventionTracker(rec.vessels, DT)
    for part in step_blocks(rec, block * len(rec.vessels)):
        tracker.add(part)
    assert tracker.result() == interventions(rec, DT)


def test_the_counts_are_those_of_a_loop_over_the_messages() -> None:
    rng = np.random.default_rng(7)
    status = {v: rng.choice([0.0, 1.0, 1.0, 2.0, N], size=200).tolist() for v in (1, 2)}
    for v, s in status.items():
        got = next(x for x in interventions(record(status), DT).vessels if x.vessel == v)
        given = [x for x in s if not math.isnan(x)]
        runs = sum(1 for active, _ in itertools.groupby(x > 0 for x in given) if active)
        assert got.counts == FilterCounts(len(given), sum(x > 0 for x in given), runs,
                                          sum(x == 2 for x in given))


def _doc(on: bool = True, fraction: float = 0.017, runs: int = 6,
         contacts: tuple[tuple[str, float], ...] = (("1-2", 0.43),)) -> dict[str, object]:
    return {"on": on, "active_fraction": fraction, "interventions": runs, "fallback_steps": 0,
            "contacts": [{"vessel": int(c[0]), "contact": c, "active_s": s} for c, s in contacts]}


def test_the_summary_line() -> None:
    assert filter_line(_doc()) == ("safety filter: active 1.7 % of vessel-steps, 6 "
                                   "interventions, 0 fallback steps; most: 1-2 0.43 s")
    assert filter_line(_doc(on=False)) == "safety filter: off"
    quiet = filter_line(_doc(fraction=0.0, runs=0, contacts=()))
    assert quiet == "safety filter: active 0.0 % of vessel-steps, 0 interventions, 0 fallback steps"
    # a share below a tenth of a percent is not shown as none
    assert "active 0.025 % of" in filter_line(_doc(fraction=0.00025, runs=1))
    four = (("1-2", 0.5), ("2-1", 0.4), ("3-obstacle 0", 0.3), ("4-3", 0.2))
    assert filter_line(_doc(contacts=four)).endswith(
        "most: 1-2 0.50 s, 2-1 0.40 s, 3-obstacle 0 0.30 s")
