"""Mutated bundled scenarios: every one either parses, and then a short simulation of it runs
and stays finite, or is refused with one ScenarioError line naming the problem; through the
command line, a refused file gives that line and exit 2 and starts nothing."""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flotilla.common.scenario.bounds import FIELDS
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.table import ScenarioError
from flotilla.common.simulation.fleet import simulate
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.inputs.toml_text import to_toml
from flotilla.launch.results.files import run_metrics
from tests.cli_helpers import flotilla
from tests.conftest import SCENARIOS, scenario_data

NAMES = sorted(p.stem for p in SCENARIOS.glob("*.toml"))
SHORT_S = 0.2  # every mutant is cut to this long first: the test is about input, not runs
MAX_SIM_STEPS = 100  # and a mutant that parses is simulated for at most this many steps

ODD_VALUES: list[Any] = [
    0, -1, 1, 0.0, -0.0, 1e-300, -1e-300, 1e-9, 1e6, 1e300, -1e300, 1e308, -1e308,
    math.inf, -math.inf, math.nan, 10**400, -(10**400), 2**63, 2**64, True, False,
    "", "x", "../../etc", "a/b", ".hidden", [], [1e308, 1e308, 1e308], [0, 0], {}, {"x": 1},
    [[[[[1.0]]]]],
]


def _short(data: dict[str, Any]) -> dict[str, Any]:
    data = copy.deepcopy(data)
    data["duration"] = SHORT_S
    if "final_window_s" in data.get("metrics", {}):
        data["metrics"]["final_window_s"] = SHORT_S
    return data


BASES = {n: _short(scenario_data(n)) for n in NAMES}


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path in the document: tables, arrays and their members, leaves."""
    out: list[tuple[Any, ...]] = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


def _get(node: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        node = node[p]
    return node


@st.composite
def mutants(draw: st.DrawFn) -> dict[str, Any]:
    data = copy.deepcopy(BASES[draw(st.sampled_from(NAMES))])
    path = draw(st.sampled_from(_paths(data)))
    parent, last = _get(data, path[:-1]), path[-1]
    op = draw(st.sampled_from(("value", "value", "edge", "edge", "scale", "delete", "add", "nest")))
    field = next((p for p in reversed(path) if isinstance(p, str)), "")
    if op == "edge" and field in FIELDS:  # the largest or smallest value allowed: it must run
        b = FIELDS[field]
        edges = [b.low, b.high, math.inf] if b.inf_ok else [b.low, b.high]
        value = draw(st.sampled_from(edges))
        parent[last] = [value] * len(parent[last]) if isinstance(parent[last], list) else value
    elif op == "value":
        parent[last] = draw(st.sampled_from(ODD_VALUES) | st.floats() | st.integers())
    elif op == "scale":  # the same number, absurdly larger or smaller: finite, out of range
        if isinstance(parent[last], int | float) and not isinstance(parent[last], bool):
            parent[last] = parent[last] * draw(st.sampled_from((1e6, 1e-6, -1.0, 1e30, -1e30)))
    elif op == "delete":
        del parent[last]
    elif op == "add":
        target = parent if isinstance(parent, dict) else data
        target[draw(st.sampled_from(("extra", "dt2", "Name", "follower_")))] = 1
    else:
        parent[last] = [parent[last]]
    return data


def _check_parsed(sc: Scenario) -> None:
    """A scenario that parses runs: a short simulation raises nothing and stays finite."""
    sc = replace(sc, duration=sc.dt * min(sc.steps, MAX_SIM_STEPS))
    rows = simulate(sc)
    for m in rows:
        values = (m.t, *m.pose, *m.nu, *m.qd, *m.qdd, *m.qddd)
        assert all(math.isfinite(x) for x in values), (m.vessel, m.step, values)
    metrics = run_metrics(sc, rows)
    assert math.isfinite(metrics.final_error_m) and math.isfinite(metrics.max_error_m)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutants())
def test_a_mutant_parses_and_runs_or_is_refused_in_one_line(data: dict[str, Any]) -> None:
    try:
        sc = parse_scenario(data, "mutant")
    except ScenarioError as exc:
        assert "\n" not in str(exc) and str(exc).strip()
        return
    _check_parsed(sc)


@pytest.mark.parametrize("name", NAMES)
def test_every_number_at_either_end_of_its_range_runs_or_is_refused(name: str) -> None:
    """The ranges themselves are safe: each number in turn at its smallest and its largest
    allowed value (inf where allowed) parses and runs finitely, or is refused by a rule that
    involves another field (one line, too)."""
    base = BASES[name]
    ran = 0
    for path in _paths(base):
        field = next((p for p in reversed(path) if isinstance(p, str)), "")
        if field not in FIELDS:
            continue
        b = FIELDS[field]
        for value in [b.low, b.high, *([math.inf] if b.inf_ok else [])]:
            data = copy.deepcopy(base)
            parent, last = _get(data, path[:-1]), path[-1]
            old = parent[last]
            parent[last] = [value] * len(old) if isinstance(old, list) else value
            try:
                sc = parse_scenario(data, name)
            except ScenarioError as exc:
                assert "\n" not in str(exc)
                continue
            _check_parsed(sc)
            ran += 1
    assert ran > 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(NAMES),
    st.floats(0, 1),
    st.sampled_from([b"\xff", b"\xc3\x28", b"\x80", b"\xed\xa0\x80", b"\x00", b"\xfe\xff"]),
)
def test_a_file_with_bytes_that_are_not_utf8_is_refused_in_one_line(
    tmp_path_factory: pytest.TempPathFactory, name: str, where: float, junk: bytes
) -> None:
    text = (SCENARIOS / f"{name}.toml").read_bytes()
    at = int(where * len(text))
    path = tmp_path_factory.mktemp("bytes") / "mutant.toml"
    path.write_bytes(text[:at] + junk + text[at:])
    with pytest.raises(ScenarioError) as exc:
        load_scenario(str(path))
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("depth", [100, 2_000, 100_000])
def test_deeply_nested_arrays_are_refused_in_one_line(tmp_path: Path, depth: int) -> None:
    path = tmp_path / "deep.toml"
    path.write_text((SCENARIOS / "paper.toml").read_text() + "\n[extra]\nx = "
                    + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(str(path))
    message = str(exc.value)
    assert "\n" not in message
    assert ("nested too deeply" in message) if depth > 100 else ("extra: unknown key" in message)


# A few mutants through the command line (each a process: slow), one per kind of failure the
# issue found giving a traceback, a hang or silent acceptance.
CLI_CASES: list[tuple[str, str, Any, str]] = [
    ("paper", "leader.rate", 1e300, r"leader.rate: 1e+300 is out of range: must be within (0, 10]"),
    ("paper", "follower.0.velocity", [1e308, 0.0, 0.0], "follower[0].velocity[0]: 1e+308 is out"),
    ("paper", "leader.radius", 10**400, "leader.radius: an integer of 401 digits is out of range"),
    ("paper", "dt", 1e-9, "dt: 1e-09 is out of range: must be within [0.0001, 1] s"),
    ("paper", "controller.k1", 1e308, "controller.k1: 1e+308 is out of range"),
    ("paper", "metrics.final_window_s", 60.0, "metrics.final_window_s: 60 s is longer than"),
    ("paper", "name", "../outside", "name: '../outside' is not a plain name"),
    # a surge limit too small for the paper ship's cruise speed: the hull it makes cannot be
    ("paper", "controller.tau1_max", 0.01, "controller: tau1_max = 0.01, tau2_max = 2 make "
     "[model] a vessel that cannot be: hull 'paper': cruise_speed_m_s = 0.875 exceeds the top"),
]


def _set(data: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    data = copy.deepcopy(data)
    *head, last = [int(p) if p.isdigit() else p for p in dotted.split(".")]
    node: Any = data
    for p in head:
        node = node[p]
    node[last] = value
    return data


@pytest.mark.parametrize(("name", "key", "value", "message"), CLI_CASES)
@pytest.mark.parametrize("command", ["simulate", "run"])
def test_refused_mutants_exit_2_with_one_line_and_start_nothing(
    tmp_path: Path, command: str, name: str, key: str, value: Any, message: str
) -> None:
    path = tmp_path / "mutant.toml"
    path.write_text(to_toml(_set(scenario_data(name), key, value)))
    out = tmp_path / "out"
    r = flotilla(command, str(path), "--out", str(out), timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not out.exists()  # run makes DIR/vessels before its first process: none started


def test_a_non_utf8_file_through_the_command_line(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes((SCENARIOS / "paper.toml").read_bytes() + "# caf\u00e9\n".encode("latin-1"))
    r = flotilla("run", str(path), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1
    assert "not UTF-8 text" in r.stderr and not (tmp_path / "out").exists()


def test_the_bundled_scenarios_parse() -> None:
    """The bounds leave every bundled scenario as it was, and its short version, which the
    mutations start from, parses too (else every mutant would be refused for being short)."""
    for n in NAMES:
        with (SCENARIOS / f"{n}.toml").open("rb") as f:
            parse_scenario(tomllib.load(f), n)
        parse_scenario(BASES[n], n)
