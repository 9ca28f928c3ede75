"""Every bad flag: one line naming it, exit 2, and nothing started or written."""

from __future__ import annotations

from pathlib import Path

import pytest

from flotilla.common.scenario.bounds import MAX_FOLLOWERS
from flotilla.common.scenario.fleets import generate_fleet
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.table import ScenarioError
from tests.cli_helpers import flotilla

CASES = [
    (["simulate", "paper", "--delay", "nan"], "argument --delay: nan is not a number"),
    (["run", "paper", "--delay", "inf"], "argument --delay: inf is out of range: must be within"),
    (["run", "paper", "--jitter", "inf"], "argument --jitter: inf is out of range"),
    (["simulate", "paper", "--loss", "nan"], "argument --loss: nan is not a number"),
    (["run", "paper", "--loss", "1.5"], "--loss: 1.5 is out of range: must be within [0, 1]"),
    (["leader", "paper", "--start-at", "nan"], "argument --start-at: 'nan'"),
    (["vessel", "paper", "--id", "1", "--start-at", "inf"], "argument --start-at: 'inf'"),
    (["leader", "paper", "--start-at", "1e300"], "within 2 days of now"),
    (["leader", "paper", "--start-at", "now+1e300"], "within 2 days of now"),
    (["simulate", "paper", "--jobs", "0"], "argument --jobs: 0 is out of range"),
    (["simulate", "paper", "--monte-carlo", "2", "--box", "0", "inf", "0", "1"], "--box: inf"),
    (["sweep", "paper", "--delay", "0,nan"], "--delay nan is not a number"),
    (["sweep", "paper", "--jitter", "inf"], "--jitter inf is out of range"),
    (["generate", "1001"], f"must be within [1, {MAX_FOLLOWERS}]"),
    (["simulate", "paper", "--net-seed", "1" + "0" * 30], "an integer of 31 digits"),
    (["simulate", "paper", "--current", "nan", "0"], "argument --current: SPEED nan is not a"),
    (["run", "paper", "--current", "0.1", "400"],
     "argument --current: DIRECTION_DEG 400 is out of range: must be within [-360, 360]"),
    (["run", "paper", "--current", "6", "0"], "--current 6 0: 6 m/s is faster than vessel 1"),
    (["vessel", "paper", "--id", "1", "--current", "6", "0"], "--current 6 0: 6 m/s is faster"),
    (["leader", "paper", "--current", "5", "0"], "--current 5 0: the leader's 0.875 m/s"),
    (["sweep", "paper", "--current-towards", "0,nan"], "--current-towards nan is not a number"),
    (["sweep", "paper", "--current-speed", "11"], "--current-speed 11 is out of range"),
    (["simulate", "paper", "--monte-carlo", "2", "--model-error", "1"],
     "argument --model-error: 1 is out of range: must be within [0, 0.9]"),
    (["simulate", "paper", "--monte-carlo", "2", "--current-max", "-1"],
     "argument --current-max: -1 is out of range"),
]


@pytest.mark.parametrize(("argv", "message"), CASES, ids=[" ".join(c[0]) for c in CASES])
def test_a_bad_number_is_one_line_and_exit_2(tmp_path: Path, argv: list[str], message: str) -> None:
    out = tmp_path / "out"
    extra = [] if argv[0] == "generate" else ["--out", str(out)]
    r = flotilla(*argv, *extra, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not out.exists()  # nothing written: no vessel process was started


@pytest.mark.parametrize("command", ["simulate", "run", "sweep"])
def test_out_an_existing_file_or_under_one(tmp_path: Path, command: str) -> None:
    file = tmp_path / "file"
    file.write_text("mine\n")
    for out, message in ((file, "exists and is not a directory"),
                         (file / "sub", "cannot create it: Not a directory")):
        r = flotilla(command, "paper", "--out", str(out), timeout=60)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert f"--out {out}: {message}" in r.stderr, r.stderr
    assert file.read_text() == "mine\n"


def test_generate_out_a_directory(tmp_path: Path) -> None:
    r = flotilla("generate", "3", "--out", str(tmp_path))
    assert r.returncode == 2 and "is a directory, not a file" in r.stderr
    assert len(r.stderr.splitlines()) == 1


def test_a_fleet_at_the_maximum_as_a_chain_parses_without_recursion() -> None:
    """A 1,000-deep chain (the fleet maximum): depths and order come from iterations."""
    data = generate_fleet(MAX_FOLLOWERS, "line", "chain", 3.0, 0.1)
    data["name"] = "chain"
    sc = parse_scenario(data, check_reference=False)
    assert sc.formation.depth(MAX_FOLLOWERS) == MAX_FOLLOWERS
    assert sc.formation.order == tuple(range(MAX_FOLLOWERS + 1))


def test_a_fleet_over_the_maximum_is_refused() -> None:
    data = generate_fleet(MAX_FOLLOWERS, "grid", "tree", 3.0, 0.1)
    data["follower"].append(dict(data["follower"][-1], id=MAX_FOLLOWERS + 1))
    with pytest.raises(ScenarioError, match=r"^follower: 1,001 followers: a fleet has at most"):
        parse_scenario(data)


@pytest.mark.parametrize("name", ["../up", "a/b", ".hidden", "a b", "", "x" * 65, "caf\u00e9"])
def test_a_name_that_is_not_plain_is_refused(name: str) -> None:
    data = generate_fleet(2, duration=0.1) | {"name": name}
    with pytest.raises(ScenarioError, match=r"^name: "):
        parse_scenario(data)


@pytest.mark.skipif(not Path("/proc/self").exists(), reason="needs Linux's /proc")
@pytest.mark.parametrize("command", ["simulate", "run"])
def test_out_where_no_directory_can_be_made(command: str) -> None:
    """What no permission check foresees (root passes them all): /proc takes no new
    directory; the mkdir's own error is the line, before any process starts."""
    r = flotilla(command, "paper", "--out", "/proc/flotilla-run", timeout=60)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "--out /proc/flotilla-run" in r.stderr and "cannot create it" in r.stderr


def test_a_process_started_by_hand_refuses_an_out_that_is_a_file(tmp_path: Path) -> None:
    """observe, vessel and leader check --out while parsing (they claim no run directory)."""
    file = tmp_path / "file"
    file.write_text("mine\n")
    for argv in (["observe", "paper"], ["leader", "paper"], ["vessel", "paper", "--id", "1"]):
        r = flotilla(*argv, "--out", str(file), timeout=60)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert f"argument --out: {file}: is a file, not a directory" in r.stderr, r.stderr
