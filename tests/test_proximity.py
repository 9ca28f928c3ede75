"""Closest approach (common/results/proximity.py) against a brute-force loop."""

from __future__ import annotations

import itertools
import json
import math
from operator import itemgetter
from pathlib import Path

import numpy as np
import pytest

from flotilla.common.results.proximity import (
    ApproachTracker,
    closest_approach,
    fleet_minimum,
    pairs_within,
)
from flotilla.common.results.record import Track
from flotilla.common.scenario.fleets import generate_fleet
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import SafetyConfig, Scenario
from flotilla.common.scenario.table import ScenarioError
from flotilla.launch.results.files import (
    ALL_PAIRS_VESSELS,
    CLOSEST_PAIRS,
    SHOWN_PAIRS,
    approach_document,
    approach_lines,
    run_approach,
)
from tests.cli_helpers import flotilla
from tests.conftest import scenario_data

HULL, SAFETY = 0.2, 0.5


def random_track(
    vessels: int, steps: int, seed: int, spread: float = 3.0, gaps: bool = True
) -> Track:
    """Vessels wandering in a small box (so that pairs come close); with gaps: absent
    messages, and a few present ones with a non-finite position (a diverged vessel)."""
    rng = np.random.default_rng(seed)
    ids = tuple(sorted(rng.choice(2 * vessels + 10, vessels, replace=False).tolist()))
    walk = np.cumsum(rng.normal(0.0, 0.05, (steps, vessels, 3)), axis=0)
    pose = walk + rng.uniform(-spread, spread, (1, vessels, 3))
    present = rng.random((steps, vessels)) > 0.2
    present[:, 0] &= np.arange(steps) % 7 != 0  # a vessel with a regular gap
    if not gaps:
        present[:] = True
    pose[~present] = np.nan
    bad = rng.random((steps, vessels)) < 0.01
    if gaps:
        pose[bad & present, 0] = np.inf
    step_ids = np.sort(rng.choice(10 * steps, steps, replace=False)).astype(np.int64)
    t = np.where(present, step_ids[:, None] * 0.01, np.nan)
    return Track(ids, step_ids, present, t, pose)


def brute(track: Track) -> dict[tuple[int, int], tuple[float, int, float]]:
    """(a, b) -> (distance, step, t) of the first minimum, by a loop over every step and pair."""
    out: dict[tuple[int, int], tuple[float, int, float]] = {}
    nv = len(track.vessels)
    for r in range(len(track.steps)):
        for i in range(nv):
            for j in range(i + 1, nv):
                if not (track.present[r, i] and track.present[r, j]):
                    continue
                xi, yi = track.pose[r, i, :2].tolist()
                xj, yj = track.pose[r, j, :2].tolist()
                if not all(math.isfinite(v) for v in (xi, yi, xj, yj)):
                    continue
                dx, dy = xi - xj, yi - yj
                d = math.sqrt(dx * dx + dy * dy)
                key = (track.vessels[i], track.vessels[j])
                if key not in out or d < out[key][0]:
                    out[key] = (d, int(track.steps[r]), float(track.t[r, i]))
    return out


def rows(track: Track, sl: slice | np.ndarray) -> Track:
    return Track(track.vessels, track.steps[sl], track.present[sl], track.t[sl], track.pose[sl])


def test_every_pair_is_the_brute_force_loop() -> None:
    track = random_track(7, 300, seed=1)
    want = brute(track)
    got = closest_approach(track, HULL, SAFETY)
    assert got.every_pair
    assert {(p.a, p.b) for p in got.pairs} == set(want)
    for p in got.pairs:
        d, step, t = want[(p.a, p.b)]
        assert (p.distance_m, p.step, p.t_s) == (d, step, t), p.name
        assert p.clearance_m == p.distance_m - 2 * HULL
    distances = [p.distance_m for p in got.pairs]
    assert distances == sorted(distances)
    assert got.closest == got.pairs[0]
    below = sorted(d for d, _, _ in want.values() if d < SAFETY)
    assert [p.distance_m for p in got.violations] == below
    assert got.violation_count == len(below) > 0


def test_blocks_in_any_order_give_the_same_result() -> None:
    track = random_track(6, 200, seed=2)
    whole = closest_approach(track, HULL, SAFETY)
    tracker = ApproachTracker(track.vessels, HULL, SAFETY)
    cuts = [0, 1, 17, 90, 91, 200]
    blocks = [rows(track, slice(a, b)) for a, b in itertools.pairwise(cuts)]
    for b in reversed(blocks):
        tracker.add(b)
    tracker.add(rows(track, slice(0, 0)))  # an empty block
    assert tracker.result() == whole


def test_ties_go_to_the_earliest_step() -> None:
    pose = np.zeros((4, 2, 3))
    pose[:, 1, 0] = [1.0, 0.3, 0.3, 2.0]  # the minimum, 0.3 m, twice
    steps = np.array([0, 1, 2, 3])
    t = np.tile((steps * 0.1)[:, None], (1, 2))
    track = Track((0, 5), steps, np.ones((4, 2), dtype=bool), t, pose)
    tracker = ApproachTracker((0, 5), HULL, SAFETY)
    tracker.add(rows(track, slice(2, 4)))
    tracker.add(rows(track, slice(0, 2)))
    (p,) = tracker.result().pairs
    assert (p.name, p.distance_m, p.step, p.t_s) == ("0-5", 0.3, 1, 0.1)
    assert p.clearance_m == pytest.approx(-0.1)


def test_pairs_never_together_are_left_out() -> None:
    present = np.array([[True, True, False], [False, True, True]])
    pose = np.zeros((2, 3, 3))
    pose[:, :, 0] = [[0.0, 1.0, 0.0], [0.0, 1.0, 3.0]]
    t = np.where(present, 0.0, np.nan)
    track = Track((0, 1, 2), np.array([0, 1]), present, t, pose)
    got = closest_approach(track, HULL, SAFETY)
    assert [(p.name, p.distance_m) for p in got.pairs] == [("0-1", 1.0), ("1-2", 2.0)]
    assert got.pair_count == 3


@pytest.mark.parametrize("gaps", [True, False], ids=["gaps", "whole"])  # step by step, blocks
@pytest.mark.parametrize("keep", [1, 5, 40])
def test_pruned_equals_brute_force(keep: int, gaps: bool) -> None:
    # 40 vessels (780 pairs): pruned as soon as brute_force_pairs is below that
    track = random_track(40, 120, seed=3, spread=6.0, gaps=gaps)
    full = closest_approach(track, HULL, SAFETY)
    brute_kept = ApproachTracker(track.vessels, HULL, SAFETY, keep)
    pruned = ApproachTracker(track.vessels, HULL, SAFETY, keep, brute_force_pairs=10)
    assert pruned.pruned and not brute_kept.pruned
    brute_kept.add(track)
    for lo in range(0, 120, 25):
        pruned.add(rows(track, slice(lo, lo + 25)))
    a, b = brute_kept.result(), pruned.result()
    assert a == b
    assert not a.every_pair and len(a.pairs) == keep
    assert a.pairs == full.pairs[:keep]
    assert a.violation_count == full.violation_count > 0


def test_a_pile_up_counts_every_violation() -> None:
    # 300 vessels within 0.4 m of each other: every pair is a violation
    rng = np.random.default_rng(4)
    pose = np.zeros((3, 300, 3))
    pose[:, :, :2] = rng.uniform(0.0, 0.28, (3, 300, 2))
    track = Track(
        tuple(range(300)), np.arange(3), np.ones((3, 300), bool), np.zeros((3, 300)), pose
    )
    got = closest_approach(track, HULL, SAFETY, keep=20)
    assert len(got.pairs) == 20 and got.violation_count == 300 * 299 // 2


@pytest.mark.parametrize("gaps", [True, False], ids=["gaps", "whole"])  # step by step, blocks
def test_fleet_minimum_per_step(gaps: bool) -> None:
    track = random_track(8, 150, seed=5, gaps=gaps)
    xy, valid = track.pose[:, :, :2], track.present
    d, a, b = fleet_minimum(xy, valid)
    kd = fleet_minimum(xy, valid, brute_force_pairs=0)
    assert np.array_equal(d, kd[0]) and np.array_equal(a, kd[1]) and np.array_equal(b, kd[2])
    for r in range(len(track.steps)):
        one = brute(rows(track, slice(r, r + 1)))
        if not one:
            assert d[r] == math.inf and a[r] == b[r] == -1
            continue
        (va, vb), (dist, _, _) = min(one.items(), key=lambda kv: kv[1][0])
        col = track.column
        assert (d[r], a[r], b[r]) == (dist, col[va], col[vb])


@pytest.mark.parametrize("gaps", [True, False], ids=["gaps", "whole"])
def test_pairs_within_a_radius_per_step(gaps: bool) -> None:
    track = random_track(9, 60, seed=11, gaps=gaps)
    xy, valid = track.pose[:, :, :2], track.present
    found = pairs_within(xy, valid, 1.5)
    assert all(np.array_equal(x, y) for x, y in
               zip(found, pairs_within(xy, valid, 1.5, brute_force_pairs=0), strict=True))
    expected = [
        (r, i, j)
        for r in range(len(track.steps))
        for i, j in itertools.combinations(range(len(track.vessels)), 2)
        if valid[r, i] and valid[r, j] and np.isfinite(xy[r, [i, j]]).all()
        and math.dist(xy[r, i], xy[r, j]) <= 1.5
    ]
    assert list(zip(*(a.tolist() for a in found), strict=True)) == expected
    assert expected  # some pairs are that close
    assert all(len(a) == 0 for a in pairs_within(xy[:, :1], valid[:, :1], 1.5))


# --- [safety] ---------------------------------------------------------------------------------


def distances(safety: SafetyConfig) -> tuple[float, float, float, float]:
    """The safety distance and hull radius, and the filter's own copies of them."""
    f = safety.filter
    return (safety.hull_radius_m, safety.safety_distance_m, f.hull_radius, f.distance)


def test_safety_defaults(paper: Scenario) -> None:
    assert distances(paper.safety) == (0.2, 0.5, 0.2, 0.5)
    assert not paper.safety.filter.on  # the paper's method alone
    data = scenario_data("paper")
    data["safety"] = {"hull_radius_m": 0.3}
    # the default safety distance follows the hull: two radii and the margin
    assert distances(parse_scenario(data).safety) == (0.3, 0.7, 0.3, 0.7)
    assert parse_scenario(data).safety.filter.on  # Flotilla's default elsewhere
    data["safety"] = {"hull_radius_m": 0.0, "safety_distance_m": 0.0}
    assert distances(parse_scenario(data).safety) == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"hull_radius_m": -0.1}, r"safety\.hull_radius_m: -0.1 is out of range: .* \[0, 100\] m"),
        ({"hull_radius_m": "big"}, r"safety\.hull_radius_m: expected a number"),
        ({"safety_distance_m": -1.0}, r"safety\.safety_distance_m: -1 is out of range"),
        ({"safety_distance_m": math.nan}, r"safety\.safety_distance_m: nan is not a number"),
        ({"safety_distance_m": math.inf}, r"safety\.safety_distance_m: inf is out of range"),
        ({"safety_distance_m": True}, r"safety\.safety_distance_m: expected a number"),
        ({"safety_distance_m": 0.3}, r"safety\.safety_distance_m: 0.3 m is below two hull radii"),
        ({"margin_m": 0.1}, r"safety\.margin_m: unknown key"),
        (0.5, r"safety: expected a table"),
    ],
)
def test_bad_safety_values_name_the_key(table: object, message: str) -> None:
    data = scenario_data("paper")
    data["safety"] = table
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(data)


# --- metrics.json and the summary -------------------------------------------------------------


def test_a_crossing_is_reported_in_metrics_and_summary(tmp_path: Path) -> None:
    # vessels 1 and 2 start in each other's slots and, without the safety filter, pass within
    # 0.44 m: the run still converges (exit 0), and the violation is in metrics.json and on
    # the terminal
    from tests.cli_helpers import variant

    safety = {**scenario_data("crossing")["safety"], "filter": False}
    path = variant(tmp_path, "crossing", safety=safety)
    r = flotilla("simulate", str(path), "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    ca = json.loads((tmp_path / "metrics.json").read_text())["closest_approach"]
    assert ca["every_pair"] and ca["fleet_pairs"] == len(ca["pairs"]) == 6  # no virtual leader
    assert ca["violations"] == ["1-2"] and ca["violation_count"] == 1
    closest = ca["closest"]
    assert closest["pair"] == "1-2" and closest == {"pair": "1-2", **ca["pairs"]["1-2"]}
    assert 0.4 < closest["distance_m"] < 0.5 and 2.0 < closest["t_s"] < 2.5
    assert closest["clearance_m"] == pytest.approx(closest["distance_m"] - 0.4)
    assert list(ca["pairs"].values()) == sorted(ca["pairs"].values(), key=itemgetter("distance_m"))
    flagged = [line for line in r.stdout.splitlines() if "TOO CLOSE" in line]
    assert len(flagged) == 2, r.stdout
    assert flagged[0].split()[:1] == ["1-2"]
    assert flagged[1].startswith("TOO CLOSE: 1 pair closer than the safety distance 0.5 m: 1-2")


def test_the_paper_run_has_no_violation(tmp_path: Path) -> None:
    r = flotilla("simulate", "paper", "--out", str(tmp_path))
    assert r.returncode == 0 and "TOO CLOSE" not in r.stdout
    assert "safety: no pair closer than 0.5 m (hull radius 0.2 m, 6 pairs)" in r.stdout
    ca = json.loads((tmp_path / "metrics.json").read_text())["closest_approach"]
    assert ca["violations"] == [] and ca["closest"]["pair"] == "1-4"


def test_a_large_fleet_keeps_the_closest_pairs_only() -> None:
    data = generate_fleet(ALL_PAIRS_VESSELS + 1, "grid", "tree", 3.0, 1.0)  # 51 hulls, a leader
    sc = parse_scenario(data)
    track = random_track(52, 30, seed=6, spread=4.0)
    track = Track(sc.formation.vessels, track.steps, track.present, track.t, track.pose)
    doc = approach_document(run_approach(sc, track))
    assert not doc["every_pair"] and len(doc["pairs"]) == CLOSEST_PAIRS
    assert doc["fleet_pairs"] == 51 * 50 // 2  # the virtual leader is no hull
    assert doc["violation_count"] > len(doc["violations"]) == CLOSEST_PAIRS
    lines = approach_lines(doc)
    assert len(lines) == 1 + SHOWN_PAIRS + 1
    assert f"TOO CLOSE: {doc['violation_count']} pairs closer" in lines[-1]
    assert lines[-1].count(",") >= 10 and "more)" in lines[-1]
