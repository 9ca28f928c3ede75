"""`flotilla sweep` on the batch engine: the same table on either engine, each row its own
`simulate` run and saying which engine ran it, the progress, and the heat map beside the table.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from flotilla.common.simulation.plan import unsupported
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.results.study_figures import (
    FAILED_COLOUR,
    SWEEP_PNG,
    sweep_maps,
    write_sweep_figure,
)
from flotilla.launch.studies.sweep_cmd import Condition, condition_scenario
from tests.cli_helpers import flotilla, variant

# 8 conditions, three axes: a map per current; the paper's fleet settles at 10.8 s, so that in
# 12 s some conditions converge and some (the delayed ones) do not
GRID = ("--delay", "0,50", "--loss", "0,0.2", "--current-speed", "0,0.1", "--seed", "3")
SEED = 3


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The grid swept on each engine (compiled on two workers, scalar in the command's own
    process), and the scenario it was made from."""
    tmp = tmp_path_factory.mktemp("sweep")
    path = variant(tmp, "paper", duration=12.0)
    runs: dict[str, Any] = {"path": path}
    for engine, jobs in (("compiled", "2"), ("scalar", "1")):
        out = tmp / engine
        r = flotilla("sweep", str(path), *GRID, "--engine", engine, "--jobs", jobs,
                     "--out", str(out))
        assert r.returncode == 0, r.stderr
        runs[engine] = {"out": out, "stdout": r.stdout, "stderr": r.stderr,
                        "doc": json.loads((out / "sweep.json").read_text())}
    return runs


def _without_engine(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "engine"} for r in rows]


def _table_without_engine(out: Path) -> list[str]:
    return [line.rsplit("|", 2)[0] for line in (out / "sweep.md").read_text().splitlines()]


def test_either_engine_gives_the_same_table(sweeps: dict[str, Any]) -> None:
    compiled, scalar = sweeps["compiled"], sweeps["scalar"]
    rows = compiled["doc"]["conditions"]
    assert len(rows) == 8
    assert _without_engine(rows) == _without_engine(scalar["doc"]["conditions"])
    assert _table_without_engine(compiled["out"]) == _table_without_engine(scalar["out"])
    # the grid is not all alike: the delay's steady error keeps some from converging
    assert {r["converged"] for r in rows} == {True, False}
    assert len({r["final_error_m"] for r in rows}) == 8


def test_each_row_says_which_engine_ran_it(sweeps: dict[str, Any]) -> None:
    scenario = load_scenario(str(sweeps["path"]))
    compiled = sweeps["compiled"]["doc"]
    assert compiled["engine"] == "compiled"
    expected = []
    for r in compiled["conditions"]:
        c = Condition(r["delay_ms"], r["loss"], r["jitter_ms"], r["compensate"],
                      r["current_m_s"], r["towards_deg"])
        expected.append("scalar" if unsupported(condition_scenario(scenario, c, SEED))
                        else "compiled")
    assert [r["engine"] for r in compiled["conditions"]] == expected
    assert "compiled" in expected  # the unimpaired conditions at least
    assert {r["engine"] for r in sweeps["scalar"]["doc"]["conditions"]} == {"scalar"}
    md = (sweeps["compiled"]["out"] / "sweep.md").read_text().splitlines()
    assert md[0].endswith("| engine |")
    assert [line.rsplit("|", 2)[1].strip() for line in md[2:]] == expected
    assert "8 scalar" in sweeps["scalar"]["stdout"]


def test_a_row_is_its_own_simulate_run(sweeps: dict[str, Any], tmp_path: Path) -> None:
    (row,) = [r for r in sweeps["compiled"]["doc"]["conditions"]
              if (r["delay_ms"], r["loss"], r["current_m_s"]) == (50.0, 0.2, 0.1)]
    out = tmp_path / "one"
    r = flotilla("simulate", str(sweeps["path"]), "--delay", "50", "--loss", "0.2",
                 "--net-seed", str(SEED), "--current", "0.1", "0", "--out", str(out))
    assert r.returncode in (0, 1), r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    for key in ("settle_time_s", "final_error_m", "max_error_m", "converged"):
        assert row[key] == doc[key], key
    closest = doc["closest_approach"]["closest"]
    assert (row["closest_m"], row["closest_pair"], row["closest_t_s"]) == (
        closest["distance_m"], closest["pair"], closest["t_s"])
    assert row["violates"] == (doc["closest_approach"]["violation_count"] > 0)


def test_each_condition_says_how_close_it_came(sweeps: dict[str, Any]) -> None:
    doc = sweeps["compiled"]["doc"]
    rows = doc["conditions"]
    safety = doc["closest_approach"]["safety_distance_m"]
    for r in rows:
        assert r["violates"] == (r["closest_m"] < safety)
        assert r["starts_too_close"] == (r["start_closest_m"] < safety)
        assert r["closest_m"] <= r["start_closest_m"]
    # the conditions share the scenario's initial poses
    assert len({r["start_closest_m"] for r in rows}) == 1
    worst = min(rows, key=lambda r: r["closest_m"])
    assert doc["closest_approach"]["worst_closest_m"] == worst["closest_m"]
    assert doc["closest_approach"]["violating"] == sum(r["violates"] for r in rows)
    assert "closest approach: worst" in sweeps["compiled"]["stdout"]
    md = (sweeps["compiled"]["out"] / "sweep.md").read_text().splitlines()
    assert "| closest (m) | engine |" in md[0]
    header = (sweeps["compiled"]["out"] / "sweep.csv").read_text().splitlines()[0].split(",")
    assert {"closest_m", "violates", "start_closest_m", "starts_too_close"} <= set(header)


def test_a_sweep_fails_on_a_violation_when_asked(tmp_path: Path) -> None:
    from tests.conftest import scenario_data

    data = scenario_data("crossing")
    path = variant(tmp_path, "crossing", safety={**data["safety"], "filter": False},
                   duration=5.0)
    args = ("sweep", str(path), "--delay", "0,20", "--jobs", "1", "--engine", "scalar")
    r = flotilla(*args, "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    assert "TOO CLOSE: 2 of 2 conditions came closer" in r.stdout
    assert r.stdout.count("TOO CLOSE |") == 2  # each row of the table flagged
    r = flotilla(*args, "--out", str(tmp_path / "b"), "--fail-on-violation")
    assert r.returncode == 4, r.stderr
    for name in ("sweep.csv", "sweep.json", "sweep.md", "sweep.png"):
        assert (tmp_path / "b" / name).is_file(), name


def test_the_progress_goes_to_stderr(sweeps: dict[str, Any]) -> None:
    for engine in ("compiled", "scalar"):
        assert "8/8 conditions" in sweeps[engine]["stderr"]
        assert "8/8 conditions" not in sweeps[engine]["stdout"]


def _pixels(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        assert im.size == (1600, 1000)
        return np.asarray(im.convert("RGB")).astype(int)


def _red_pixels(px: np.ndarray) -> int:
    red = np.array([int(FAILED_COLOUR[k:k + 2], 16) for k in (1, 3, 5)])
    return int((np.abs(px - red).sum(axis=2) < 40).sum())


def test_the_sweep_is_drawn_beside_its_table(sweeps: dict[str, Any]) -> None:
    out = sweeps["compiled"]["out"]
    assert SWEEP_PNG in sweeps["compiled"]["stdout"]
    px = _pixels(out / SWEEP_PNG)
    drawn = (px < 250).any(axis=2).mean()  # not white
    assert drawn > 0.3, drawn
    assert px.std() > 40.0
    assert len(np.unique((px[..., 0] << 16) | (px[..., 1] << 8) | px[..., 2])) > 200
    assert _red_pixels(px) > 1000  # the conditions that did not converge, hatched


def _doc(axes: dict[str, list[Any]], converged: bool = True) -> dict[str, Any]:
    """A sweep.json of every combination of `axes` (the others at one value), each condition
    its own final error."""
    values = {"delay_ms": [0.0], "loss": [0.0], "jitter_ms": [0.0], "compensate": [False],
              "current_m_s": [0.0], "towards_deg": [0.0], **axes}
    rows = []
    for k, combo in enumerate(itertools.product(*values.values())):
        rows.append({**dict(zip(values, combo, strict=True)), "settle_time_s": 10.0 + k,
                     "final_error_m": 0.001 * (k + 1), "max_error_m": 11.0,
                     "converged": converged, "engine": "compiled"})
    return {"scenario": "paper", "engine": "compiled", "seed": 0, "tolerance_m": 0.1,
            "conditions": rows}


def test_axes_of_one_value_collapse_and_the_others_make_small_multiples() -> None:
    maps = sweep_maps(_doc({"delay_ms": [0.0, 50.0, 100.0], "loss": [0.0, 0.1],
                            "compensate": [False, True], "jitter_ms": [5.0, 10.0]})["conditions"])
    assert [(a.key, vs) for a, vs in maps.spans] == [("delay_ms", [0.0, 50.0, 100.0]),
                                                     ("loss", [0.0, 0.1])]
    assert sorted(a.key for a, _ in maps.others) == ["compensate", "jitter_ms"]
    assert len(maps.combos) == 4  # a map per combination of the other two
    one = sweep_maps(_doc({"loss": [0.0, 0.1, 0.3]})["conditions"])
    assert [a.key for a, _ in one.spans] == ["loss"] and one.combos == [()]
    assert sweep_maps(_doc({})["conditions"]).spans == []


def test_conditions_that_did_not_converge_are_marked(tmp_path: Path) -> None:
    axes = {"delay_ms": [0.0, 50.0], "loss": [0.0, 0.1, 0.3], "compensate": [False, True]}
    fine, failed = tmp_path / "fine.png", tmp_path / "failed.png"
    write_sweep_figure(_doc(axes), fine)
    write_sweep_figure(_doc(axes, converged=False), failed)
    assert _red_pixels(_pixels(fine)) == 0
    assert _red_pixels(_pixels(failed)) > 5000


def test_a_bad_engine_is_one_line_and_exit_2(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = flotilla("sweep", "paper", "--engine", "fast", "--out", str(out))
    assert r.returncode == 2
    (line,) = r.stderr.splitlines()
    assert "argument --engine: invalid choice: 'fast'" in line, line
    assert not out.exists()
