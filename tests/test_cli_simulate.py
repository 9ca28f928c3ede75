"""`flotilla simulate` and scenario validation, through the command line."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from flotilla.launch.results.files import COLUMNS, read_trajectory
from tests.cli_helpers import flotilla, to_toml, variant
from tests.conftest import scenario_data


def test_help_lists_the_subcommands() -> None:
    r = flotilla("--help")
    assert r.returncode == 0 and "simulate" in r.stdout
    r = flotilla("simulate", "--help")
    assert r.returncode == 0 and "--monte-carlo" in r.stdout


def test_simulate_writes_trajectory_and_metrics(tmp_path: Path) -> None:
    r = flotilla("simulate", "paper", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "converged" in r.stdout and "4<-3" in r.stdout
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["mode"] == "reference" and doc["converged"] is True
    assert doc["steps"] == 3000 and doc["dt"] == 0.01 and doc["duration"] == 30.0
    assert set(doc["edges"]) == {"1<-0", "2<-1", "3<-0", "4<-2", "4<-3"}
    assert doc["final_error_m"] < 0.01 and doc["settle_time_s"] < 15.0
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0]
    assert tuple(header.split(",")) == COLUMNS
    rows = read_trajectory(tmp_path / "trajectory.csv", 0.01)
    assert len(rows) == 5 * 3001
    leader = [r for r in rows if r.vessel == 0]
    assert all(r.diagnostics is None for r in leader)
    assert {r.diagnostics.law for r in rows if r.vessel != 0} <= {"sliding", "hybrid"}


def test_trajectory_floats_read_back_exactly(tmp_path: Path, paper_rows) -> None:
    from flotilla.launch.results.files import write_trajectory

    write_trajectory(tmp_path / "t.csv", paper_rows)
    back = read_trajectory(tmp_path / "t.csv", 0.01)
    ordered = sorted(paper_rows, key=lambda m: (m.step, m.vessel))
    for a, b in zip(ordered, back, strict=True):
        assert (a.t, a.vessel, a.pose, a.nu, a.diagnostics) == (
            b.t,
            b.vessel,
            b.pose,
            b.nu,
            b.diagnostics,
        )


def test_monte_carlo_reports_rate_and_spread(tmp_path: Path) -> None:
    r = flotilla(
        "simulate",
        "paper",
        "--out",
        str(tmp_path),
        "--monte-carlo",
        "3",
        "--seed",
        "5",
        "--jobs",
        "2",
    )
    assert r.returncode == 0, r.stderr
    assert "3 converged (100%)" in r.stdout and "settle time: min" in r.stdout
    doc = json.loads((tmp_path / "monte_carlo.json").read_text())
    assert doc["convergence_rate"] == 1.0 and len(doc["runs"]) == 3


def _variant(tmp_path: Path, edit) -> Path:
    data = copy.deepcopy(scenario_data("paper"))
    edit(data)
    p = tmp_path / "bad.toml"
    p.write_text(to_toml(data))
    return p


def _set(path: str, value: Any):
    def edit(d: dict[str, Any]) -> None:
        *head, last = path.split(".")
        for k in head:
            d = d[int(k)] if k.isdigit() else d[k]
        d[last] = value

    return edit


def _delete(path: str):
    def edit(d: dict[str, Any]) -> None:
        *head, last = path.split(".")
        for k in head:
            d = d[int(k)] if k.isdigit() else d[k]
        del d[last]

    return edit


CASES = [
    ("unknown key", _set("controller.k3", 1.0), r"controller\.k3: unknown key"),
    ("unknown top key", _set("colour", "red"), r"colour: unknown key"),
    ("wrong type", _set("controller.k1", "one"), r"controller\.k1: expected a number"),
    ("missing value", _delete("dt"), r"dt: missing value"),
    ("missing leader", _delete("leader"), r"leader: missing value"),
    ("missing slot", _delete("follower.1.slot"), r"follower\[1\]\.slot: missing value"),
    ("nan", _set("model.m11", math.nan), r"model\.m11: nan is not a number: must be within \["),
    ("negative mass", _set("model.m22", -1.982), r"model\.m22: -1.982 is out of range: must be"),
    (
        "bad vector",
        _set("follower.0.pose", [0.0, 1.0]),
        r"follower\[0\]\.pose: expected an "
        r"array of 3",
    ),
    (
        "bad choice",
        _set("controller.equivalent_control", "magic"),
        r"equivalent_control: 'magic' is not one of exact, paper",
    ),
    ("cycle", _set("follower.0.neighbours", [4]), r"follower: the graph has a cycle"),
    ("weights", _set("follower.3.weights", [0.5, 0.6]), r"vessel 4: in-neighbour weights sum"),
    ("unknown neighbour", _set("follower.2.neighbours", [9]), r"edge 3<-9: vessel 9 is not in"),
    ("duplicate id", _set("follower.1.id", 1), r"follower\[1\]\.id: vessel 1 is defined twice"),
    (
        "reversing leader",
        _set("leader.theta0", 3.14159),
        r"leader: at t = 0.00 s, the leader's forward speed",
    ),
    ("uneven duration", _set("duration", 30.005), r"duration: .* not a whole number of steps"),
    (
        "negative safety distance",
        _set("safety.safety_distance_m", -0.5),
        r"safety\.safety_distance_m: -0.5 is out of range: must be within \[0, 1000\] m",
    ),
]


@pytest.mark.parametrize(("label", "edit", "message"), CASES, ids=[c[0] for c in CASES])
def test_bad_scenarios_exit_2_naming_the_key(tmp_path: Path, label, edit, message) -> None:
    r = flotilla("simulate", str(_variant(tmp_path, edit)), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, (label, r.stdout, r.stderr)
    assert r.stderr.count("\n") == 1, r.stderr  # one clear line, no traceback
    import re

    assert re.search(message, r.stderr), r.stderr
    assert not (tmp_path / "out" / "trajectory.csv").exists()


def test_unreadable_inputs_exit_2(tmp_path: Path) -> None:
    r = flotilla("simulate", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "no such scenario file" in r.stderr
    bad = tmp_path / "broken.toml"
    bad.write_text("dt = = 1\n")
    r = flotilla("simulate", str(bad))
    assert r.returncode == 2 and "not valid TOML" in r.stderr
    r = flotilla("simulate", "paper", "--monte-carlo", "2", "--box", "1", "0", "0", "1")
    assert r.returncode == 2 and "empty box" in r.stderr


# --- the safety distance and --fail-on-violation ----------------------------------------------


def _crossing_without_filter(tmp_path: Path) -> Path:
    """crossing, its safety filter off: vessels 1 and 2 pass closer than the safety distance."""
    from tests.cli_helpers import variant

    data = scenario_data("crossing")
    return variant(tmp_path, "crossing", safety={**data["safety"], "filter": False})


def test_fail_on_violation_exits_4_after_writing_every_result(tmp_path: Path) -> None:
    from flotilla.launch.inputs.flags import EXIT_SAFETY_VIOLATION

    path = _crossing_without_filter(tmp_path)
    r = flotilla("simulate", str(path), "--out", str(tmp_path / "plain"))
    assert r.returncode == 0, r.stderr  # converged: the exit code says no more by default
    assert "TOO CLOSE: 1 pair" in r.stdout and "safety filter: off" in r.stdout
    out = tmp_path / "failing"
    r = flotilla("simulate", str(path), "--out", str(out), "--fail-on-violation", "--plot")
    assert r.returncode == EXIT_SAFETY_VIOLATION == 4, r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["converged"] and doc["closest_approach"]["violations"] == ["1-2"]
    for name in ("trajectory.csv", "recording.rrd", "paths.png", "errors.png"):
        assert (out / name).is_file(), name
    assert not list(out.glob("*.partial"))
    text = " ".join(flotilla("simulate", "--help").stdout.split())  # as wrapped at any width
    assert "Exit code 0 converged" in text and "4 with --fail-on-violation" in text


def test_the_filter_keeps_head_on_clear_and_says_how(tmp_path: Path) -> None:
    # --engine scalar: the compiled engine does not model the filter yet
    r = flotilla("simulate", "head_on", "--engine", "scalar", "--out", str(tmp_path),
                 "--fail-on-violation")
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads((tmp_path / "metrics.json").read_text())
    f = doc["safety_filter"]
    assert f["on"] and f["interventions"] >= 2 and set(f["vessels"]) == {"1", "2"}
    assert f["active_steps"] == sum(v["active_steps"] for v in f["vessels"].values())
    assert f["active_fraction"] == f["active_steps"] / f["steps"]
    assert f["steps"] == 2 * (doc["steps"] + 1)  # every follower message
    assert {c["contact"] for c in f["contacts"]} >= {"1-2", "2-1"}
    (line,) = [ln for ln in r.stdout.splitlines() if ln.startswith("safety filter:")]
    assert f"{f['interventions']} interventions" in line and "most: " in line
    # what metrics.json says is what trajectory.csv holds
    from flotilla.common.results.interventions import interventions
    from flotilla.launch.results.files import read_record

    rec = read_record(tmp_path / "trajectory.csv", 0.01)
    assert interventions(rec, 0.01).counts == (
        f["steps"], f["active_steps"], f["interventions"], f["fallback_steps"])


def test_monte_carlo_reports_each_draws_closest_approach(tmp_path: Path) -> None:
    # a box of 2 x 2 m for the leader and four followers: some draw starts too close. 6 of the
    # paper's 30 s: every draw's closest approach is within them (measured: the same four
    # distances, to the bit, as over the 30 s)
    paper = variant(tmp_path, "paper", duration=6.0)
    args = ("simulate", str(paper), "--monte-carlo", "4", "--seed", "1", "--jobs", "1",
            "--box", "-1", "1", "-1", "1", "--engine", "scalar")
    r = flotilla(*args, "--out", str(tmp_path / "a"))
    assert r.returncode in (0, 1), r.stderr
    doc = json.loads((tmp_path / "a" / "monte_carlo.json").read_text())
    summary = doc["closest_approach"]
    assert summary["safety_distance_m"] == 0.5
    runs = doc["runs"]
    for run in runs:
        poses = [p[:2] for p in run["initial_poses"].values()]
        followers = min(math.dist(a, b) for i, a in enumerate(poses) for b in poses[i + 1:])
        assert run["start_closest_m"] <= followers  # the leader's start counts too
        assert run["closest_m"] <= run["start_closest_m"]
        assert run["starts_too_close"] == (run["start_closest_m"] < 0.5)
        assert run["violates"] == (run["closest_m"] < 0.5)
    assert summary["worst_closest_m"] == min(r["closest_m"] for r in runs)
    assert summary["violating"] == sum(r["violates"] for r in runs) >= 1
    assert summary["starting_too_close"] == sum(r["starts_too_close"] for r in runs) >= 1
    (line,) = [ln for ln in r.stdout.splitlines() if ln.startswith("closest approach:")]
    assert f"{summary['violating']} of 4 draws came closer" in line
    assert f"{summary['starting_too_close']} of them started closer" in line
    r = flotilla(*args, "--out", str(tmp_path / "b"), "--fail-on-violation")
    assert r.returncode == 4, r.stderr
    assert (tmp_path / "b" / "monte_carlo.json").is_file()
    assert (tmp_path / "b" / "monte_carlo.png").is_file()
