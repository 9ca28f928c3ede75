"""The sea on the command line: --current on simulate, run (and the vessel processes it starts)
and sweep; sweeping the current; Monte Carlo draws of the current and the model error; the sea
in metrics.json and the summary."""

from __future__ import annotations

import csv
import json
import math
import subprocess
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from flotilla.common.plant.current import Current, CurrentVariation
from flotilla.common.scenario.montecarlo import (
    DrawPlan,
    PoseBox,
    draw_currents,
    draw_plants,
    draw_scenarios,
    error_seed,
)
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.sea import PlantConfig, check_types
from flotilla.common.scenario.table import ScenarioError
from flotilla.common.simulation.fleet import simulate
from flotilla.launch.cli import build_parser
from flotilla.launch.fleet.launch_config import launch_config
from flotilla.launch.fleet.process_argv import observer_argv, vessel_argv
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.inputs.sea_flags import apply_sea_arguments
from flotilla.launch.results.files import write_trajectory
from flotilla.launch.results.sea_summary import sea_document, sea_line
from flotilla.launch.studies import simulate_cmd, sweep_cmd
from tests.cli_helpers import flotilla, variant
from tests.conftest import scenario_data


def _short(tmp: Path, name: str = "paper", duration: float = 6.0, **changes: Any) -> Path:
    return variant(tmp, name, duration=duration, **changes)


# --current, handed on


def test_run_hands_the_current_on_to_every_vessel(tmp_path: Path) -> None:
    argv = ["run", "paper", "--out", str(tmp_path), "--viewer", "none", "--insecure",
            "--current", "0.1", "-90"]
    launch = launch_config(build_parser("run").parse_args(argv))
    assert launch.scenario.sea.current == Current(0.1, -90.0)
    assert launch.sea_argv == ("--current", "0.1", "-90.0")
    for v in (0, 1, 4):
        child = vessel_argv(launch, v, [])
        assert child[-3:] == ["--current", "0.1", "-90.0"]
        # the vessel process reads the same sea back from its command line
        args = build_parser(child[0]).parse_args(child)
        sea = apply_sea_arguments(load_scenario(args.scenario), args).sea
        assert sea == launch.scenario.sea
    # and the observer, whose recording draws the current
    assert observer_argv(launch, [], None)[-3:] == ["--current", "0.1", "-90.0"]
    args = build_parser("observe").parse_args(observer_argv(launch, [], None))
    assert apply_sea_arguments(load_scenario(args.scenario), args).sea == launch.scenario.sea


def test_without_the_flag_the_scenario_keeps_its_sea(tmp_path: Path) -> None:
    argv = ["run", "mixed_fleet", "--out", str(tmp_path), "--viewer", "none", "--insecure"]
    launch = launch_config(build_parser("run").parse_args(argv))
    assert launch.sea_argv == () and launch.scenario == load_scenario("mixed_fleet")
    assert "--current" not in vessel_argv(launch, 1, [])


def test_the_flag_keeps_the_scenarios_variation() -> None:
    sc = load_scenario("paper")
    swing = CurrentVariation(600.0, 0.2, 10.0)
    sc = replace(sc, sea=replace(sc.sea, current=Current(0.05, 0.0, swing)))
    args = build_parser("simulate").parse_args(["simulate", "paper", "--current", "0.1", "30"])
    assert apply_sea_arguments(sc, args).sea.current == Current(0.1, 30.0, swing)


def test_a_current_a_type_cannot_beat_is_refused_as_the_file_would_be(tmp_path: Path) -> None:
    r = flotilla("simulate", "mixed_fleet", "--current", "0.3", "10", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "--current 0.3 10: the leader's" in r.stderr and "vessel 2 (cybership2)" in r.stderr
    assert not (tmp_path / "o").exists()


def test_simulate_in_a_current_records_and_names_the_sea(tmp_path: Path) -> None:
    path = _short(tmp_path)
    r = flotilla("simulate", str(path), "--current", "0.1", "60", "--out", str(tmp_path / "c"))
    assert r.returncode in (0, 1), r.stderr
    assert r.stdout.splitlines()[1] == "sea: current 0.1 m/s towards 60 deg"
    doc = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert doc["current"] == {"speed_m_s": 0.1, "towards_deg": 60.0, "variation": None}
    assert doc["wind"] is None
    assert doc["plant"] == {"model": "full", "error": 0.0, "error_seed": 0}
    assert doc["vessel_types"] == {"1": "paper", "2": "paper", "3": "paper", "4": "paper"}
    r = flotilla("simulate", str(path), "--out", str(tmp_path / "still"))
    assert "sea:" not in r.stdout
    assert json.loads((tmp_path / "still" / "metrics.json").read_text())["current"] is None
    still = (tmp_path / "still" / "trajectory.csv").read_text()
    assert still != (tmp_path / "c" / "trajectory.csv").read_text()


@pytest.mark.slow
def test_a_lockstep_run_in_a_current_equals_the_simulation(tmp_path: Path) -> None:
    path = _short(tmp_path, duration=3.0)
    sea = ("--current", "0.1", "60")
    r = flotilla("simulate", str(path), *sea, "--out", str(tmp_path / "sim"))
    assert r.returncode in (0, 1), r.stderr
    r = flotilla("run", str(path), *sea, "--out", str(tmp_path / "run"), "--viewer", "none",
                 "--insecure", "--quiet")
    assert r.returncode in (0, 1), r.stderr
    assert "sea: current 0.1 m/s towards 60 deg" in r.stdout
    for name in ("trajectory.csv",):
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "sim" / name).read_bytes()
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["current"]["towards_deg"] == 60.0


# the sea in metrics.json and the summary


def _scenario(tmp: Path, name: str, **changes: Any) -> Scenario:
    return load_scenario(str(_short(tmp, name, **changes)))


def test_the_summary_names_the_sea_where_it_is_not_the_default(tmp_path: Path) -> None:
    sc = _scenario(
        tmp_path, "mixed_fleet",
        current={"speed": 0.1, "towards_deg": 60.0},
        wind={"speed": 3.0, "towards_deg": 200.0, "gust_speed": 1.0},
        plant={"error": 0.3, "error_seed": 4},
    )
    doc = sea_document(sc)
    assert doc["wind"] == {"speed_m_s": 3.0, "towards_deg": 200.0, "gust_speed_m_s": 1.0}
    assert doc["plant"] == {"model": "full", "error": 0.3, "error_seed": 4}
    assert sea_line(doc) == (
        "sea: current 0.1 m/s towards 60 deg; wind 3 m/s towards 200 deg, gusts 1 m/s; "
        "plant full, error ±30 % (seed 4); types: 1 usv2m, 2 cybership2, 3 paper, 4 usv2m"
    )
    assert sea_line(sea_document(load_scenario("paper"))) is None
    assert sea_line({}) is None  # a metrics.json from before the sea
    nominal = _scenario(tmp_path, "paper", plant={"model": "nominal"})
    assert sea_line(sea_document(nominal)) == "sea: plant nominal"


def test_a_large_fleets_types_are_counted() -> None:
    types = {str(v): "usv2m" if v % 4 else "paper" for v in range(1, 101)}
    assert sea_line({"vessel_types": types}) == "sea: types: 75 × usv2m, 25 × paper"


# sweeping the current


def test_sweep_has_the_current_as_axes(tmp_path: Path) -> None:
    path = _short(tmp_path)
    out = tmp_path / "sweep"
    r = flotilla("sweep", str(path), "--current-speed", "0,0.1", "--current-towards", "0,90",
                 "--jobs", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "| compensation | current (m/s) | towards (deg) |" in r.stdout
    assert "4 conditions" in r.stdout
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [(float(x["current_m_s"]), float(x["towards_deg"])) for x in rows] == [
        (0.0, 0.0), (0.0, 90.0), (0.1, 0.0), (0.1, 90.0)
    ]
    conditions = json.loads((out / "sweep.json").read_text())["conditions"]
    by = {(c["current_m_s"], c["towards_deg"]): c["final_error_m"] for c in conditions}
    assert by[(0.0, 0.0)] == pytest.approx(by[(0.0, 90.0)], rel=1e-9)  # still water
    assert by[(0.1, 0.0)] != by[(0.1, 90.0)]
    assert "| 0.1 | 90 |" in (out / "sweep.md").read_text()


def test_sweep_defaults_to_the_scenarios_own_current(tmp_path: Path) -> None:
    path = _short(tmp_path, current={"speed": 0.05, "towards_deg": 30.0})
    out = tmp_path / "sweep"
    r = flotilla("sweep", str(path), "--current-towards", "120", "--jobs", "1", "--out", str(out))
    assert r.returncode == 0, r.stderr
    (c,) = json.loads((out / "sweep.json").read_text())["conditions"]
    assert (c["current_m_s"], c["towards_deg"]) == (0.05, 120.0)


def test_sweep_refuses_a_current_a_type_cannot_beat(tmp_path: Path) -> None:
    r = flotilla("sweep", "paper", "--current-speed", "0,6,7", "--out", str(tmp_path / "s"))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "--current-speed 6: 6 m/s is faster than vessel 1 (paper)" in r.stderr
    assert not (tmp_path / "s").exists()


def test_the_lockstep_engine_hands_the_current_to_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[list[str]] = []

    def fake_run(argv: list[str], **_: Any) -> subprocess.CompletedProcess[str]:
        seen.append(argv)
        out = Path(argv[argv.index("--out") + 1])
        out.mkdir(parents=True)
        doc = {"settle_time_s": 1.0, "final_error_m": 0.01, "max_error_m": 1.0,
               "converged": True}
        (out / "metrics.json").write_text(json.dumps(doc))
        write_trajectory(out / "trajectory.csv", simulate(one_step))  # what a run writes too
        return subprocess.CompletedProcess(argv, 0)

    one_step = parse_scenario({**scenario_data("paper"), "duration": 0.01})
    monkeypatch.setattr(sweep_cmd.subprocess, "run", fake_run)
    c = sweep_cmd.Condition(0.0, 0.0, 0.0, False, 0.1, -45.0)
    outcome = sweep_cmd._lockstep(Path("paper.toml"), parse_scenario(scenario_data("paper")),
                                  c, 3, tmp_path)
    assert outcome.converged and seen[0][seen[0].index("--current") + 1:][:2] == ["0.1", "-45.0"]


# Monte Carlo draws of the sea and the model


def test_current_draws_are_seeded_and_within_range() -> None:
    base = Current(0.0, 0.0, CurrentVariation(100.0, 0.1))
    a = draw_currents(base, 0.15, seed=7, draws=50)
    assert a == draw_currents(base, 0.15, seed=7, draws=50)
    assert a != draw_currents(base, 0.15, seed=8, draws=50)
    assert a[:10] == draw_currents(base, 0.15, seed=7, draws=10)  # more draws, same first ones
    assert all(0.0 <= c.speed_m_s <= 0.15 and 0.0 <= c.towards_deg < 360.0 for c in a)
    assert all(c.variation == base.variation for c in a)
    assert max(c.towards_deg for c in a) - min(c.towards_deg for c in a) > 180.0


def test_plant_draws_each_have_their_own_seed() -> None:
    plants = draw_plants(PlantConfig("nominal", 0.0, 5), 0.3, seed=0, draws=20)
    assert all(p.model == "nominal" and p.error == 0.3 for p in plants)
    assert len({p.error_seed for p in plants}) == 20
    assert [p.error_seed for p in plants] == [error_seed(0, k) for k in range(20)]
    assert error_seed(0, 3) != error_seed(1, 3)
    assert all(0 <= p.error_seed <= 2**63 - 1 for p in plants)


def test_drawing_the_sea_leaves_the_poses_drawn_as_before() -> None:
    sc = load_scenario("paper")
    poses_only = draw_scenarios(sc, DrawPlan(5, seed=3))
    everything = draw_scenarios(sc, DrawPlan(5, 3, PoseBox(), 0.3, 0.15))
    assert [d.poses for d in poses_only] == [d.poses for d in everything]
    kept = draw_scenarios(sc, DrawPlan(2, 3, None, 0.2, None))
    assert all(d.poses is None and d.scenario.followers == sc.followers for d in kept)
    assert all(d.scenario.sea.current == sc.sea.current for d in kept)


def test_monte_carlo_draws_the_current_and_the_model_error(tmp_path: Path) -> None:
    path = _short(tmp_path, duration=15.0)
    out = tmp_path / "mc"
    r = flotilla("simulate", str(path), "--monte-carlo", "3", "--model-error", "0.3",
                 "--current-max", "0.15", "--keep-poses", "--seed", "4", "--jobs", "2",
                 "--out", str(out))
    assert r.returncode in (0, 1), r.stderr
    head = r.stdout.splitlines()[0]
    assert head.startswith(
        "paper: 3 draws (model error ±30 %, current 0-0.15 m/s, scenario poses; seed 4), "
    ), head
    doc = json.loads((out / "monte_carlo.json").read_text())
    assert (doc["model_error"], doc["current_max"], doc["keep_poses"]) == (0.3, 0.15, True)
    assert doc["box"] is None and doc["failed"] == 0
    for k, run in enumerate(doc["runs"]):
        assert "initial_poses" not in run and run["failed"] is None
        assert 0.0 <= run["current"]["speed_m_s"] <= 0.15
        assert 0.0 <= run["current"]["towards_deg"] < 360.0
        assert run["plant_error"] == {"fraction": 0.3, "seed": error_seed(4, k)}
    if doc["settle_time_s"]:
        assert "90th percentile" in r.stdout
        assert set(doc["settle_time_s"]) == {"min", "median", "p90", "max"}


def test_monte_carlo_still_draws_poses_by_default(tmp_path: Path) -> None:
    path = _short(tmp_path)
    r = flotilla("simulate", str(path), "--monte-carlo", "2", "--current-max", "0.1",
                 "--jobs", "1", "--out", str(tmp_path / "mc"))
    assert r.returncode in (0, 1), r.stderr
    assert "2 draws (current 0-0.1 m/s, random poses; seed 0)" in r.stdout
    doc = json.loads((tmp_path / "mc" / "monte_carlo.json").read_text())
    assert doc["keep_poses"] is False and doc["model_error"] is None
    assert all(set(run["initial_poses"]) == {"1", "2", "3", "4"} for run in doc["runs"])
    assert all(run["plant_error"] == {"fraction": 0.0, "seed": 0} for run in doc["runs"])


def _valid(sc: Scenario) -> bool:
    try:
        check_types(sc.followers, sc.sea, sc.dt)
    except ScenarioError:
        return False
    return True


def test_a_draw_whose_hull_cannot_be_fails_with_its_reason(tmp_path: Path) -> None:
    """mixed_fleet's CyberShip II, its coefficients off by up to 90 %: some draws make its
    sway and yaw unstable at rest. A seed whose first of two draws does, and second does not:"""
    path = _short(tmp_path, "mixed_fleet")
    sc = load_scenario(str(path))
    seed = next(
        s for s in range(1000)
        if [_valid(d.scenario) for d in draw_scenarios(sc, DrawPlan(2, s, None, 0.9))]
        == [False, True]
    )
    out = tmp_path / "mc"
    r = flotilla("simulate", str(path), "--monte-carlo", "2", "--model-error", "0.9",
                 "--seed", str(seed), "--keep-poses", "--jobs", "2", "--out", str(out))
    assert r.returncode == 1, r.stderr
    doc = json.loads((out / "monte_carlo.json").read_text())
    assert doc["failed"] == 1 and doc["runs"][0]["converged"] is False
    reason = doc["runs"][0]["failed"]
    assert reason.startswith(("plant.error: vessel ", "dt: ")), reason
    assert f"1 draw failed: {reason}" in r.stdout.splitlines()
    assert doc["runs"][1]["failed"] is None


def test_the_settle_spread() -> None:
    spread = simulate_cmd.settle_spread([float(x) for x in range(1, 11)])
    assert spread == {"min": 1.0, "median": 5.5, "p90": pytest.approx(9.1), "max": 10.0}
    assert simulate_cmd.settle_spread([]) is None
    assert math.isclose(simulate_cmd.settle_spread([2.0])["p90"], 2.0)  # type: ignore[index]


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--model-error", "0.3"], "--model-error says what Monte Carlo draws: give --monte-carlo"),
        (["--keep-poses"], "--keep-poses says what Monte Carlo draws"),
        (["--monte-carlo", "2", "--keep-poses"], "--keep-poses: then nothing is drawn"),
        (["--monte-carlo", "2", "--current-max", "0.1", "--current", "0.1", "0"],
         "--current-max draws each run's current: leave out --current"),
        (["--monte-carlo", "2", "--current-max", "6"], "--current-max 6: 6 m/s is faster"),
    ],
)
def test_bad_draw_flags_are_one_line(tmp_path: Path, flags: list[str], message: str) -> None:
    r = flotilla("simulate", "paper", *flags, "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert message in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()
